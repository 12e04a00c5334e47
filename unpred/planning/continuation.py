"""Plans continued from earlier ones: the optimum under nearby weights, found from a known plan.

The two-stage intervals plan every test lane change again under each bootstrap resample's
weights, which differ from the fitted ones by about a standard error. Started from the neutral
start (:func:`unpred.planning.planner.plan`), each of those plans costs a full L-BFGS run, and
the plan it reaches may sit on another branch of local optima (pass or fall back, change lanes
early or late) than the fitted plan, for reasons of the optimiser's path rather than of the
weights. Continued from the fitted plan, a few preconditioned steps reach the optimum under the
new weights on the fitted plan's branch, the plan u*(theta) that moves smoothly with theta.

``continued_plans``: L-BFGS from ``init``, its metric from the first step the reward's exact
Hessian at the plan it continues, under the fitted weights. The rows of one scenario stacked
once per weight vector share that metric: it is assembled and factored once per scenario, not
once per row (the resampled weights are within a few standard errors of the fitted ones, and
L-BFGS's pairs correct the metric for the difference). The planner's Newton polish finishes
the rows L-BFGS leaves short, so every plan is held to the same gradient test as a cold one.

``linearised_plans``: the first-order change of the optimum instead of a new optimisation. At
a strict maximum u* of R = theta^T F (N scenarios, p features, D = 2K), g(u*, theta) =
sum_j theta_j grad F_j(u*) = 0; differentiating it in theta (the implicit function theorem),

    du*/dtheta_k = s_k = A^-1 G_k,   A = -sum_j theta_j H_j(u*),   G_k = grad F_k(u*),

so u*(theta') ~ u*(theta) + sum_k s_k (theta'_k - theta_k), exact to first order in the change
of the weights, the same order as the linearised bootstrap that draws them
(:mod:`unpred.irl.uncertainty.bootstrap`). One Hessian per scenario replaces B plans.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator
from dataclasses import replace

import torch
from torch import Tensor

from unpred.data.scenarios import ScenarioBatch
from unpred.planning.optimisers import Hessian, damped_cholesky
from unpred.planning.planner import PlannerConfig, PlanResult, plan
from unpred.reward.derivatives import feature_derivatives, weighted_hessian
from unpred.reward.linear import LinearReward

log = logging.getLogger(__name__)

SENSITIVITY_CHUNK = 256
"""Scenarios per pass of the sensitivities (p (2K)^2 float64 each: 1.1 MB at K = 70, p = 7)."""


def _derivatives_in_chunks(
    scene: ScenarioBatch, reward: LinearReward, actions: Tensor
) -> Iterator[tuple[Tensor, Tensor]]:
    """(G, Hs) of ``reward``'s features at ``actions`` (N, K, 2), ``SENSITIVITY_CHUNK``
    scenarios at a time (G (n, p, D), Hs (n, p, D, D))."""
    for first in range(0, scene.num_scenarios, SENSITIVITY_CHUNK):
        rows = slice(first, first + SENSITIVITY_CHUNK)
        yield feature_derivatives(
            scene.select(rows), actions[rows], reward.config, reward.normaliser, reward.features
        )


def fitted_factors(scene: ScenarioBatch, reward: LinearReward, actions: Tensor) -> Tensor:
    """(N, D, D) lower Cholesky factors of -H_R (damped to be positive definite,
    :func:`unpred.planning.optimisers.damped_cholesky`) of ``reward`` at ``actions`` (N, K, 2)."""
    actions = actions.to(device=scene.ego_states.device, dtype=torch.float64)
    parts = [
        damped_cholesky(weighted_hessian(reward.theta, Hs))
        for _, Hs in _derivatives_in_chunks(scene, reward, actions)
    ]
    return torch.cat(parts)


def shared_metric(factors: Tensor) -> Hessian:
    """The planner's ``metric`` of :func:`continued_plans`: row r takes factors[r mod N]."""
    n = len(factors)
    return lambda u, rows: factors[rows % n].to(u)


def continued_plans(
    scene: ScenarioBatch,
    reward: LinearReward,
    config: PlannerConfig,
    init: Tensor,
    theta: Tensor | None = None,
    factors: Tensor | None = None,
) -> PlanResult:
    """The plans of ``scene`` (M scenarios) under ``reward`` (or per-scenario ``theta``
    (M, p)) continued from ``init`` (M, K, 2): L-BFGS preconditioned from its first step,
    then the planner's Newton polish where it falls short. ``factors`` (N, D, D): the
    metric's Cholesky factors (:func:`fitted_factors`) of the first N scenarios, scenario m
    taking those of m mod N (scenes stacked once per weight vector share them); those of
    ``reward`` at ``init`` when None. ``starts`` is ("init",)."""
    scene = scene.to(dtype=torch.float64)
    if factors is None:
        factors = fitted_factors(scene, reward, init)
    warm = replace(config, method="lbfgs", precondition_after=0, precondition_every=0)
    return plan(scene, reward, warm, theta=theta, init=init, metric=shared_metric(factors))


def optimum_sensitivities(theta: Tensor, G: Tensor, Hs: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """(chol, ok, s) at plans u* under ``theta`` (p,), from G (N, p, D), Hs (N, p, D, D) there:
    chol (N, D, D) the lower Cholesky factor of A = -sum_j theta_j H_j (I where A is not
    positive definite), ok (N,) A positive definite, s (N, p, D) du*/dtheta = A^-1 G_k (0 where
    not ok)."""
    d = G.shape[-1]
    A = -weighted_hessian(theta, Hs)
    chol, info = torch.linalg.cholesky_ex(A)
    ok = info == 0
    if not bool(ok.all()):
        chol[~ok] = torch.eye(d, dtype=A.dtype, device=A.device)
    s = torch.cholesky_solve(G.mT, chol).mT
    return chol, ok, s * ok[:, None, None].to(s)


def plan_sensitivities(
    scene: ScenarioBatch, reward: LinearReward, actions: Tensor
) -> tuple[Tensor, Tensor]:
    """(s, ok) at the plans ``actions`` (N, K, 2) of ``scene`` under ``reward``: s (N, p, D)
    du*/dtheta (module docstring), ok (N,) A positive definite there (a strict maximum; s = 0
    elsewhere)."""
    parts, oks = [], []
    for G, Hs in _derivatives_in_chunks(scene, reward, actions):
        _, ok, s = optimum_sensitivities(reward.theta, G, Hs)
        parts.append(s)
        oks.append(ok)
    if not parts:
        d = 2 * scene.horizon
        return actions.new_zeros(0, len(reward.theta), d), torch.zeros(0, dtype=torch.bool)
    return torch.cat(parts), torch.cat(oks)


def linearised_plans(
    scene: ScenarioBatch, reward: LinearReward, actions: Tensor, thetas: Tensor
) -> tuple[Tensor, Tensor]:
    """(plans (B, N, K, 2), ok (N,)): the plans ``actions`` (N, K, 2) under ``reward.theta``
    moved to first order to each weight vector of ``thetas`` (B, p). Where ok is False the
    plan is not a strict maximum and has no first-order change: it is returned unmoved."""
    actions = actions.to(device=scene.ego_states.device, dtype=torch.float64)
    s, ok = plan_sensitivities(scene.to(dtype=torch.float64), reward, actions)
    delta = thetas.to(actions) - reward.theta.to(actions)  # (B, p)
    du = torch.einsum("npd,bp->bnd", s, delta)
    return actions[None] + du.view(len(thetas), *actions.shape), ok
