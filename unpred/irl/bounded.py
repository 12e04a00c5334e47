"""One bound-constrained maximisation of the Laplace likelihood by L-BFGS-B
(``IRLConfig.solver = "lbfgsb"``; the default is :mod:`unpred.irl.newton`), and the terms both
solvers share (docs/method/irl.md).

Shapes as in :mod:`unpred.irl.likelihood`: G (N, p, D), Hs (N, p, D, D), theta (p,).

Optimiser: scipy L-BFGS-B with bounds rather than the paper's SLSQP: it keeps every iterate
inside the box (theta >= 0 holds exactly, by projection; SLSQP may evaluate slightly outside
it), stops on a projected-gradient test, the KKT condition we report, and needs only the
closed-form gradient. It works in variables scaled by 1 / sqrt(diagonal of the information)
(:func:`variable_scale`). Where a trial point leaves the positive-definite domain the
objective returns a finite value worse than any seen so far (it never sees an infinity, which
makes L-BFGS-B report false convergence), so its line search backs off. theta_r is either
held fixed or the last variable, with the augmented-Lagrangian terms of :class:`Penalty`.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.optimize
from torch import Tensor
from tqdm.auto import tqdm

from unpred.irl.likelihood import laplace_hessian, laplace_log_likelihood, laplace_value_and_grad
from unpred.irl.result import IRLConfig


@dataclass
class Penalty:
    """Augmented-Lagrangian terms on theta_r = 0: the fit maximises mean L_n - lam r - mu/2 r^2."""

    lam: float = 0.0
    mu: float = 0.0


@dataclass
class Trace:
    """Where the solves of one fit report to.

    history: one entry per L-BFGS-B iteration over all solves (see ``IRLResult.history``);
    callback: the caller's, called with each entry; bar: the fit's progress bar, one step per
    solve (one outer iteration of the augmented Lagrangian, or the exact solve).
    """

    history: list[dict[str, Any]]
    callback: Callable[[dict[str, Any]], None] | None
    bar: tqdm


class _Objective:
    """-(mean_n L_n - penalty) in scaled variables x = (theta, [theta_r]) / scale, for scipy.

    Outside the positive-definite domain it returns a finite value above every value seen,
    rising linearly from the best point toward the trial point, so that L-BFGS-B's line search
    backs off instead of meeting an infinity.
    """

    def __init__(
        self,
        G: Tensor,
        Hs: Tensor,
        scale: np.ndarray,
        theta_r: float | None,
        penalty: Penalty,
        outer: int,
        trace: Trace,
    ) -> None:
        self.G, self.Hs, self.scale = G, Hs, scale
        self.fixed_r = theta_r  # None: theta_r is the last variable
        self.penalty, self.outer = penalty, outer
        self.history, self.user_callback = trace.history, trace.callback
        self.n, self.p = G.shape[0], G.shape[1]
        self.worst = -math.inf
        self.best_f, self.best_x = math.inf, None
        self.cache: dict[bytes, float] = {}
        self.iterations = 0

    def split(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        z = x * self.scale
        return z[: self.p], (float(z[self.p]) if self.fixed_r is None else self.fixed_r)

    def __call__(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        theta, r = self.split(x)
        ev = laplace_value_and_grad(theta, self.G, self.Hs, r)
        if not ev.all_ok:
            return self._outside(x)
        mean_l = float(ev.value.mean())
        f = -(mean_l - self.penalty.lam * r - 0.5 * self.penalty.mu * r * r)
        grad = -ev.grad.mean(0).cpu().numpy()
        if self.fixed_r is None:
            grad_r = -(float(ev.grad_r.mean()) - self.penalty.lam - self.penalty.mu * r)
            grad = np.append(grad, grad_r)
        self.cache[x.tobytes()] = mean_l * self.n
        self.worst = max(self.worst, f)
        if f < self.best_f:
            self.best_f, self.best_x = f, x.copy()
        return f, grad * self.scale

    def _outside(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        f_ref = self.worst if math.isfinite(self.worst) else 0.0
        f = f_ref + 1.0 + abs(f_ref)
        if self.best_x is None:
            return f, np.zeros_like(x)
        step = x - self.best_x
        dist2 = float(step @ step)
        grad = (f - self.best_f) * step / dist2 if dist2 > 0 else np.zeros_like(x)
        return f, grad

    def record(self, x: np.ndarray) -> None:
        """Per-iteration history entry (scipy callback)."""
        self.iterations += 1
        theta, r = self.split(x)
        ll = self.cache.get(x.tobytes())
        if ll is None:
            ll = float(laplace_log_likelihood(theta, self.G, self.Hs, r).sum())
        entry = {
            "iteration": len(self.history),
            "outer": self.outer,
            "log_likelihood": ll,
            "theta": theta.tolist(),
            "theta_r": r,
        }
        self.history.append(entry)
        if self.user_callback is not None:
            self.user_callback(entry)


def solve_bounded(
    G: Tensor,
    Hs: Tensor,
    theta0: np.ndarray,
    r0: float,
    free_r: bool,
    penalty: Penalty,
    scale: np.ndarray,
    config: IRLConfig,
    outer: int,
    trace: Trace,
) -> tuple[np.ndarray, float, int, str]:
    """One L-BFGS-B maximisation over theta >= 0 (and theta_r >= 0 when ``free_r``).

    Starts at (theta0 (p,), r0); ``scale`` is :func:`variable_scale`'s; ``outer`` labels the
    history entries. Advances ``trace.bar`` by one when done.

    Returns (theta, theta_r, iterations, scipy message).
    """
    x0 = np.append(theta0, r0) if free_r else theta0.copy()
    sc = scale if free_r else scale[: len(theta0)]
    objective = _Objective(G, Hs, sc, None if free_r else r0, penalty, outer, trace)
    res = scipy.optimize.minimize(
        objective,
        x0 / sc,
        jac=True,
        method="L-BFGS-B",
        bounds=[(0.0, None)] * len(x0),
        callback=lambda intermediate_result: objective.record(intermediate_result.x),
        options={"maxiter": config.max_iter, "gtol": config.gtol, "ftol": config.ftol},
    )
    x = res.x if objective.best_x is None or res.fun <= objective.best_f else objective.best_x
    theta, r = objective.split(x)
    trace.bar.set_postfix(theta_r=f"{r:.3g}", refresh=False)
    trace.bar.update(1)
    return theta, r, objective.iterations, str(res.message)


def variable_scale(theta: np.ndarray, G: Tensor, Hs: Tensor, r: float, free_r: bool) -> np.ndarray:
    """Scale of each optimisation variable: 1 / sqrt(information diagonal) at the start.

    The features' curvatures differ by orders of magnitude; in these units L-BFGS-B's first
    steps are sensible and it needs far fewer iterations (about 40 % fewer on lane changes).
    A variable with no information (a feature that is zero everywhere) falls back to the
    common scale max(theta), so that a weight at 0 can still move.

    Returns (p+1,) with theta_r's scale last when ``free_r``, else (p,).
    """
    common = float(theta.max()) or 1.0
    diag = -np.diag(laplace_hessian(theta, G, Hs, r).cpu().numpy())
    scale = np.where(diag > 0, 1.0 / np.sqrt(np.where(diag > 0, diag, 1.0)), common)
    return scale if free_r else scale[: len(theta)]
