"""Plans at the planner's optimum, tight enough to differentiate the likelihood through them.

Notation: N scenarios, K steps, D = 2K. The likelihood at the optimum depends on u*(theta) to
first order (dL_n/du* = A e), so every plan is finished by damped Newton with the exact
Hessian (the chain-rule assembly of :mod:`unpred.reward.derivatives`) to a relative gradient
|dR/du|_inf / max(1, |R|) of ``grad_tol`` (1e-10 by default, against the planner's 1e-6).

- Cold (no ``init``): :func:`unpred.planning.planner.plan` from the planner's own neutral
  starts, then the Newton polish: the plans the pipeline would use, made tight.
- Warm (``init`` (N, K, 2): the previous outer iterate's plans, moved by their first-order
  change du*/dtheta (theta' - theta), a predictor-corrector continuation): Newton from
  ``init``; where it stays short of the planner's own tolerance, the planner's L-BFGS and
  Newton again. Continuation in theta keeps each scenario on the branch of local optima it
  was on; :func:`switched` finds the ones that jumped.
- From a new start (``init`` with ``lbfgs_first``, e.g. the demonstrations): the planner's
  L-BFGS, then the Newton polish.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import torch
from torch import Tensor

from unpred.data.scenarios import ScenarioBatch
from unpred.irl.likelihood import combine
from unpred.planning.optimisers import Status, lbfgs_maximise, newton_maximise
from unpred.planning.planner import PlannerConfig, ScenarioObjective, plan
from unpred.reward.derivatives import feature_derivatives
from unpred.reward.dynamics import rollout
from unpred.reward.linear import LinearReward

log = logging.getLogger(__name__)


@dataclass
class TightPlans:
    """actions: (N, K, 2) u*; converged: (N,) relative gradient <= grad_tol after the polish;
    relative_grad: (N,); iterations: (N,) L-BFGS plus Newton iterations; newton_iterations:
    (N,) of the polish alone."""

    actions: Tensor
    converged: Tensor
    relative_grad: Tensor
    iterations: Tensor
    newton_iterations: Tensor


def reward_hessian_callback(scene: ScenarioBatch, reward: LinearReward, chunk_size: int = 16):
    """``hessian(x (n, D), rows (n,)) -> (n, D, D)``: H_R of ``reward`` at flattened actions
    of the scenarios ``rows`` (row r is scenario r mod N), for ``newton_maximise``."""
    n, k = scene.num_scenarios, scene.horizon

    def hessian(x: Tensor, rows: Tensor) -> Tensor:
        sub = scene.select(rows % n)
        G, Hs = feature_derivatives(
            sub,
            x.detach().view(-1, k, 2),
            reward.config,
            reward.normaliser,
            reward.features,
            chunk_size=chunk_size,
        )
        _, A = combine(reward.theta.to(G), G, Hs)
        return -A

    return hessian


def _newton(
    objective: ScenarioObjective,
    hessian,
    x: Tensor,
    rows: Tensor,
    planner: PlannerConfig,
    grad_tol: float,
    newton_iter: int,
):
    """Damped Newton with the exact Hessian on the ``rows`` of x (N, D)."""
    return newton_maximise(
        lambda u, sub: objective(u, rows[sub]),
        x[rows],
        hessian=lambda u, sub: hessian(u, rows[sub]),
        max_iter=newton_iter,
        grad_tol=grad_tol,
        max_line_search=planner.max_line_search,
        row_indexed=True,
    )


def _lbfgs(objective: ScenarioObjective, x: Tensor, rows: Tensor, planner: PlannerConfig):
    """L-BFGS with the planner's settings on the ``rows`` of x (N, D)."""
    return lbfgs_maximise(
        lambda u, sub: objective(u, rows[sub]),
        x[rows],
        max_iter=planner.max_iter,
        history=planner.history,
        grad_tol=planner.grad_tol,
        line_search=planner.line_search,
        max_line_search=planner.max_line_search,
        row_indexed=True,
    )


def tight_plans(
    scene: ScenarioBatch,
    reward: LinearReward,
    planner: PlannerConfig,
    init: Tensor | None = None,
    *,
    grad_tol: float = 1e-10,
    newton_iter: int = 30,
    lbfgs_first: bool = False,
) -> TightPlans:
    """u* of every scenario of ``scene`` under ``reward`` to ``grad_tol``.

    Cold (``init`` None): the planner, then Newton. Warm (``init`` (N, K, 2), e.g. the
    previous plans moved by their first-order change du*/dtheta): Newton from ``init``; the
    rows it leaves short of the planner's own ``grad_tol`` get the planner's L-BFGS from where
    Newton stopped and Newton once more. ``lbfgs_first``: from ``init``, the planner's L-BFGS
    and then Newton, the planner's own path from a new start (e.g. each demonstration: L-BFGS's
    line searches keep it nearer to its start than full Newton steps do).
    """
    scene = scene.to(dtype=torch.float64)
    n, k = scene.num_scenarios, scene.horizon
    objective = ScenarioObjective(scene, reward)
    hessian = reward_hessian_callback(scene, reward)
    all_rows = torch.arange(n)
    converged = torch.zeros(n, dtype=torch.bool)
    relative = torch.full((n,), torch.inf, dtype=torch.float64)
    iterations = torch.zeros(n, dtype=torch.long)
    newton_its = torch.zeros(n, dtype=torch.long)

    def polish(x: Tensor, rows: Tensor) -> None:
        out = _newton(objective, hessian, x, rows, planner, grad_tol, newton_iter)
        x[rows] = out.x
        converged[rows] = out.converged
        relative[rows] = out.relative_grad
        newton_its[rows] += out.iterations
        iterations[rows] += out.iterations

    if init is not None and lbfgs_first:
        x = init.detach().to(torch.float64).reshape(n, 2 * k).clone()
        out = _lbfgs(objective, x, all_rows, planner)
        x, iterations = out.x.clone(), out.iterations.clone()
        rows = all_rows[out.status != Status.NON_FINITE]
        if rows.numel():
            polish(x, rows)
    elif init is None:
        start = plan(scene, reward, planner)
        x = start.actions.reshape(n, 2 * k).clone()
        iterations += start.iterations
        rows = all_rows[start.status != Status.NON_FINITE]
        if rows.numel():
            polish(x, rows)
    else:
        x = init.detach().to(torch.float64).reshape(n, 2 * k).clone()
        polish(x, all_rows)
        # Rows Newton brought within the planner's own tolerance sit at a maximum it cannot
        # tighten (a flat or indefinite direction): L-BFGS would not help them.
        far = relative > planner.grad_tol
        rows = all_rows[far & torch.isfinite(x).all(-1)]
        if rows.numel():
            out = _lbfgs(objective, x, rows, planner)
            x[rows] = out.x
            iterations[rows] += out.iterations
            rows = rows[out.status != Status.NON_FINITE]
            if rows.numel():
                polish(x, rows)
    n_bad = int((~converged).sum())
    if n_bad:
        log.info("%d of %d plans short of relative gradient %.1e", n_bad, n, grad_tol)
    return TightPlans(
        actions=x.view(n, k, 2),
        converged=converged,
        relative_grad=relative,
        iterations=iterations,
        newton_iterations=newton_its,
    )


def plan_distance(scene: ScenarioBatch, a: Tensor, b: Tensor) -> Tensor:
    """(N,) largest distance (m) between the positions that actions a and b (N, K, 2) reach."""
    x0 = scene.ego_states[:, 0].to(a)
    pa, pb = rollout(x0, a)[..., :2], rollout(x0, b.to(a))[..., :2]
    return torch.linalg.vector_norm(pa - pb, dim=-1).amax(-1)


def switched(scene: ScenarioBatch, a: Tensor, b: Tensor, distance: float) -> Tensor:
    """(N,) bool: the plan moved by more than ``distance`` metres from a to b (N, K, 2), i.e.
    it left the local optimum it was in (a small change of theta moves a plan smoothly)."""
    return plan_distance(scene, a, b) > distance
