"""sum_n L_n at the planner's optimum as a function of theta: plans, derivatives, likelihood.

Notation as in :mod:`unpred.irl.optimum.likelihood`: N scenarios with demonstrations u_n
(the scene's ego actions), p features, D = 2K. A :class:`OptimumPoint` is theta with the
plans u*(theta) and each scenario's L_n; :meth:`OptimumObjective.differentiate` adds the
scores and the Fisher information. A scenario is used when its plan converged to
``plan_grad_tol`` and is a strict maximum (A positive definite); the others are counted, not
used. Scenarios go ``block_size`` at a time through the derivatives (and ``chunk_size`` at a
time through their assembly), so memory does not grow with N beyond (N, p, p).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import torch
from torch import Tensor

from unpred.data.scenarios import ScenarioBatch
from unpred.irl.likelihood import LOG_2PI, cholesky_factor
from unpred.irl.optimum.likelihood import (
    OptimumEval,
    curvature_at_optimum,
    gaussian_terms,
    optimum_score,
    optimum_value_and_grad,
    score_weights,
    sensitivities,
)
from unpred.irl.optimum.planning import tight_plans
from unpred.irl.optimum.result import OptimumConfig
from unpred.planning.planner import PlannerConfig
from unpred.reward.derivatives import feature_derivatives
from unpred.reward.features import FeatureConfig, FeatureNormaliser
from unpred.reward.hessian_derivative import (
    hessian_contraction_gradient,
    hessian_directional_derivatives,
)
from unpred.reward.linear import LinearReward


@dataclass
class Timing:
    """Seconds spent planning, on derivatives at the plans, and on the likelihood's algebra."""

    planning: float = 0.0
    derivatives: float = 0.0
    likelihood: float = 0.0

    def as_dict(self) -> dict[str, float]:
        return {"planning": self.planning, "derivatives": self.derivatives,
                "likelihood": self.likelihood}  # fmt: skip


@dataclass
class OptimumPoint:
    """theta (p,) with its plans and likelihood; every tensor is batched over N scenarios.

    actions: (N, K, 2) u*; converged: (N,) plan at ``plan_grad_tol``; strict: (N,) A positive
    definite; value: (N,) L_n (-inf where not used); q: (N,) e^T A e; log_det: (N,) log|A|;
    grad: (N, p) scores, fisher: (N, p, p) and sensitivity: (N, p, D) du*/dtheta, zero where
    not used (None until :meth:`OptimumObjective.differentiate`).
    """

    theta: Tensor
    actions: Tensor
    converged: Tensor
    strict: Tensor
    value: Tensor
    q: Tensor
    log_det: Tensor
    grad: Tensor | None = None
    fisher: Tensor | None = None
    sensitivity: Tensor | None = None
    # G (b, p, D) and Hs (b, p, D, D) at ``actions``, per block of scenarios, as
    # :meth:`OptimumObjective.evaluate` computed them (``keep_derivatives``): they do not depend
    # on theta, and the scores at the same plans need them again.
    derivatives: list[tuple[Tensor, Tensor]] | None = None

    @property
    def used(self) -> Tensor:
        return self.converged & self.strict

    def predicted_actions(self, theta: Tensor) -> Tensor:
        """(N, K, 2) u* + du*/dtheta (theta - self.theta): the first-order plans at theta."""
        if self.sensitivity is None:
            return self.actions
        shift = torch.einsum("npd,p->nd", self.sensitivity, theta.to(self.theta) - self.theta)
        return self.actions + shift.view_as(self.actions)

    def log_likelihood(self, rows: Tensor | None = None) -> float:
        """sum_n L_n over ``rows`` (N,) bool (default: the used ones)."""
        rows = self.used if rows is None else rows & self.used
        return float(self.value[rows].sum())

    def rescaled(self, c: float) -> OptimumPoint:
        """The point at c theta: u* is the same, A -> c A (module docstring of the likelihood).

        The kept derivatives (independent of theta) move to the new point: this one drops them,
        so that a fit holding both does not hold two copies."""
        d = self.actions.shape[1] * 2
        derivatives, self.derivatives = self.derivatives, None
        value = self.value - 0.5 * (c - 1.0) * self.q + 0.5 * d * math.log(c)
        return OptimumPoint(
            theta=self.theta * c,
            actions=self.actions,
            converged=self.converged,
            strict=self.strict,
            value=torch.where(self.used, value, self.value),
            q=self.q * c,
            log_det=self.log_det + d * math.log(c),
            derivatives=derivatives,
        )


class OptimumObjective:
    """The likelihood at the optimum of ``scene``'s demonstrations (its ego actions)."""

    def __init__(
        self,
        scene: ScenarioBatch,
        features: tuple[str, ...],
        feature_config: FeatureConfig,
        normaliser: FeatureNormaliser,
        config: OptimumConfig,
        planner: PlannerConfig,
    ):
        self.scene = scene.to(dtype=torch.float64)
        self.features = tuple(features)
        self.feature_config = feature_config
        self.normaliser = normaliser
        self.config = config
        self.planner = planner
        self.demonstrations = self.scene.ego_actions  # (N, K, 2)
        self.timing = Timing()

    @property
    def n(self) -> int:
        return self.scene.num_scenarios

    def reward(self, theta: Tensor) -> LinearReward:
        return LinearReward(
            theta.to(torch.float64), self.features, self.feature_config, self.normaliser
        )

    def _chunks(self):
        size = self.config.block_size
        for start in range(0, self.n, size):
            yield slice(start, min(start + size, self.n))

    def _derivatives(self, rows: slice, actions: Tensor) -> tuple[Tensor, Tensor]:
        return feature_derivatives(
            self.scene.select(rows),
            actions[rows],
            self.feature_config,
            self.normaliser,
            self.features,
            chunk_size=self.config.chunk_size,
        )

    def at(
        self, theta: Tensor, init: Tensor | None = None, lbfgs_first: bool = False
    ) -> OptimumPoint:
        """Plans at theta (cold, or warm from ``init`` (N, K, 2); see
        :func:`unpred.irl.optimum.planning.tight_plans`) and every L_n."""
        theta = theta.detach().to(torch.float64)
        tick = time.perf_counter()
        plans = tight_plans(
            self.scene,
            self.reward(theta),
            self.planner,
            init,
            grad_tol=self.config.plan_grad_tol,
            newton_iter=self.config.newton_iter,
            lbfgs_first=lbfgs_first,
        )
        self.timing.planning += time.perf_counter() - tick
        return self.evaluate(theta, plans.actions, plans.converged)

    def evaluate(self, theta: Tensor, actions: Tensor, converged: Tensor) -> OptimumPoint:
        """Every L_n at theta with the plans ``actions`` (N, K, 2) given (no planning)."""
        theta = theta.detach().to(torch.float64)
        n, k, _ = actions.shape
        residual = (self.demonstrations - actions).reshape(n, 2 * k)
        value = torch.full((n,), -math.inf, dtype=torch.float64)
        q = torch.zeros(n, dtype=torch.float64)
        log_det = torch.zeros(n, dtype=torch.float64)
        strict = torch.zeros(n, dtype=torch.bool)
        kept: list[tuple[Tensor, Tensor]] | None = [] if self.config.keep_derivatives else None
        for rows in self._chunks():
            tick = time.perf_counter()
            G, Hs = self._derivatives(rows, actions)
            if kept is not None:
                kept.append((G, Hs))
            tock = time.perf_counter()
            chol, ok = cholesky_factor(curvature_at_optimum(theta, Hs))
            q_rows, log_det[rows] = gaussian_terms(chol, residual[rows])
            q[rows] = q_rows * ok
            strict[rows] = ok
            self.timing.derivatives += tock - tick
            self.timing.likelihood += time.perf_counter() - tock
        used = strict & converged
        value = torch.where(used, -0.5 * q + 0.5 * log_det - k * LOG_2PI, value)
        return OptimumPoint(
            theta=theta,
            actions=actions,
            converged=converged,
            strict=strict,
            value=value,
            q=q,
            log_det=log_det,
            derivatives=kept,
        )

    def differentiate(self, point: OptimumPoint, fisher: bool = True) -> OptimumPoint:
        """``point`` with its scores (N, p) and, with ``fisher``, its Fisher information
        (N, p, p) filled in.

        The Fisher information needs every dA_k, so it takes p forward passes of the third
        derivatives (:func:`hessian_directional_derivatives`); the scores alone need
        tr(M T_k) only, one reverse pass (:func:`hessian_contraction_gradient`), which is what
        ``fisher=False`` computes (``point.fisher`` stays None)."""
        n, k, _ = point.actions.shape
        p = len(self.features)
        residual = (self.demonstrations - point.actions).reshape(n, 2 * k)
        grad = torch.zeros(n, p, dtype=torch.float64)
        info = torch.zeros(n, p, p, dtype=torch.float64)
        sensitivity = torch.zeros(n, p, 2 * k, dtype=torch.float64)
        for block, rows in enumerate(self._chunks()):
            use = point.used[rows]
            if not bool(use.any()):
                continue
            tick = time.perf_counter()
            if point.derivatives is not None:
                G, Hs = point.derivatives[block]
            else:
                G, Hs = self._derivatives(rows, point.actions)
            tock = time.perf_counter()
            sens = sensitivities(point.theta, G, Hs)
            sensitivity[rows] = sens.s * use[:, None, None]
            self.timing.likelihood += time.perf_counter() - tock
            tick2 = time.perf_counter()
            at = (self.scene.select(rows), point.actions[rows])
            reward = (point.theta, self.feature_config, self.normaliser, self.features)
            chunk = {"chunk_size": self.config.chunk_size}
            if fisher:
                T = hessian_directional_derivatives(*at, sens.s, *reward, **chunk)
            else:
                weights = score_weights(sens, residual[rows])
                contraction = hessian_contraction_gradient(*at, weights, *reward, **chunk)
            self.timing.derivatives += time.perf_counter() - tick2 + tock - tick
            tick = time.perf_counter()
            if fisher:
                ev: OptimumEval = optimum_value_and_grad(
                    point.theta, residual[rows], G, Hs, T, sens, fisher=True
                )
                grad[rows] = ev.grad * use[:, None]
                info[rows] = ev.fisher * use[:, None, None]
            else:
                score = optimum_score(residual[rows], G, Hs, sens, weights, contraction)
                grad[rows] = score * use[:, None]
            self.timing.likelihood += time.perf_counter() - tick
        point.grad = grad
        point.fisher = info if fisher else None
        point.sensitivity = sensitivity
        point.derivatives = None  # used; a fit keeps points, and each set is N p D^2 numbers
        return point
