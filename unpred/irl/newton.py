"""One bound-constrained maximisation of the Laplace likelihood by projected Newton
(docs/method/irl.md), the default solver (``IRLConfig.solver = "newton"``).

Shapes as in :mod:`unpred.irl.likelihood`: G (N, p, D), Hs (N, p, D, D), theta (p,); x is
theta, or (theta, theta_r) when theta_r is a variable of the augmented Lagrangian (q = p or
p + 1 variables).

The objective, sum_n L_n less the augmented-Lagrangian terms of :class:`Penalty` when theta_r
is a variable, is concave where every A is positive definite and -inf outside, so every
iterate stays inside that set. Each iteration:
1. the gradient and the Hessian at the current point from its Cholesky factors
   (:func:`unpred.irl.likelihood.laplace_derivatives`). Of the Hessian's two terms the
   matrix-fractional one is cheap and always exact; the log-det one costs about five times a
   gradient, so it is computed exactly at the start, whenever the steps have become small
   (the quadratically convergent end) and before the solve may stop, and in between is
   carried by BFGS updates from the exact gradients of the log-det part
   (:class:`LogdetModel`, a structured quasi-Newton model);
2. the Newton step over the box: the maximiser of the quadratic model subject to x + d >= 0
   (:func:`box_newton_step`, an active-set solve of a q-variable QP);
3. a line search from the full step, halved until every A is positive definite and the
   Armijo condition holds, or doubled while the objective keeps rising nearly as a straight
   line would (far from the optimum the quadratic model can be far too curved); the accepted
   trial's factors are the next iterate's.
It stops when a step computed with the exact Hessian is below ``IRLConfig.newton_tol`` in
every variable, relative to the larger of the variable and its standard error, with the
gradient and the exact Hessian at the final point in hand for the diagnostics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from unpred.irl.bounded import Penalty, Trace
from unpred.irl.likelihood import LaplaceEval, LaplacePoint, laplace_derivatives, laplace_point
from unpred.irl.result import IRLConfig

ARMIJO = 1e-4  # fraction of the first-order gain a step must achieve
MAX_HALVINGS = 40  # backtracking steps before the line search gives up
ROUNDING = 1e-13  # relative rounding of sum_n L_n (N terms of ~1e-16 relative each)
EXACT_BELOW = 1e-2  # relative step below which the log-det Hessian is computed exactly
EXTRAPOLATE = 0.6  # a step that gained this share of its first-order gain is tried doubled
MAX_EXTRAPOLATION = 1024.0  # longest step tried, in Newton steps


def box_newton_step(P: np.ndarray, grad: np.ndarray, lower: np.ndarray) -> np.ndarray:
    """argmax_d grad.d - 1/2 d^T P d subject to d >= lower: the Newton step over a box.

    P: (q, q) symmetric positive (semi)definite, minus the objective's Hessian; grad: (q,);
    lower: (q,) <= 0, minus the current point (the bound x + d >= 0). Primal active-set method
    (Nocedal & Wright, section 16.5) from d = 0 with the variables at their bound held there;
    a variable is released when its multiplier says the model rises inward. Solved in units
    where P has unit diagonal, since the features' curvatures differ by orders of magnitude.

    Returns d (q,).
    """
    q = len(grad)
    diag = np.diag(P).copy()
    s = np.where(diag > 0, 1.0 / np.sqrt(np.where(diag > 0, diag, 1.0)), 1.0)
    Ps, gs, ls = P * np.outer(s, s), grad * s, lower / s
    d = np.zeros(q)
    fixed = ls >= 0.0  # at the bound: held there until released
    for _ in range(4 * q + 8):
        free = ~fixed
        target = np.where(fixed, ls, 0.0)
        if free.any():
            rhs = gs[free] - Ps[np.ix_(free, fixed)] @ ls[fixed]
            block = Ps[np.ix_(free, free)]
            try:
                target[free] = np.linalg.solve(block, rhs)
            except np.linalg.LinAlgError:
                target[free] = np.linalg.lstsq(block, rhs, rcond=None)[0]
        step = target - d
        # Ratio test: the first free variable to reach its bound stops the move there.
        moving = free & (step < 0)
        ratios = np.full(q, np.inf)
        ratios[moving] = (ls[moving] - d[moving]) / step[moving]
        j = int(np.argmin(ratios))
        if ratios[j] < 1.0:
            d = d + max(ratios[j], 0.0) * step
            d[j] = ls[j]
            fixed[j] = True
            continue
        d = target
        # Multipliers of the held bounds in the minimisation of 1/2 d^T P d - grad.d: a
        # negative one means the model still rises by moving that variable inward.
        multiplier = np.where(fixed, Ps @ d - gs, np.inf)
        j = int(np.argmin(multiplier))
        if not fixed.any() or multiplier[j] >= -1e-12 * (1.0 + np.abs(gs).max()):
            break
        fixed[j] = False
    return d * s


@dataclass
class LogdetModel:
    """The log-det term of the Hessian as the solve carries it: minus an approximation of
    d2/dx2 of 1/2 sum_n log|A| (positive semidefinite), in all p + 1 variables, with the
    point x (p+1,) and gradient (p+1,) of that part where it was last updated."""

    M: np.ndarray
    x: np.ndarray
    grad: np.ndarray

    @classmethod
    def exact(cls, ev: LaplaceEval, x: np.ndarray) -> LogdetModel:
        assert ev.hessian_logdet is not None and ev.grad_logdet is not None
        return cls(-ev.hessian_logdet.cpu().numpy(), x, ev.grad_logdet.cpu().numpy())

    def updated(self, ev: LaplaceEval, x: np.ndarray) -> LogdetModel:
        """BFGS update with the step from self.x to x and the change of the exact gradient of
        the log-det part (concave: the pair's curvature y.s is >= 0); skipped when the pair
        carries no curvature."""
        assert ev.grad_logdet is not None
        grad = ev.grad_logdet.cpu().numpy()
        s, y = x - self.x, self.grad - grad
        ys, Ms = float(y @ s), self.M @ s
        sMs = float(s @ Ms)
        if ys <= 1e-12 * float(np.linalg.norm(y) * np.linalg.norm(s)) or sMs <= 0:
            return LogdetModel(self.M, x, grad)
        M = self.M - np.outer(Ms, Ms) / sMs + np.outer(y, y) / ys
        return LogdetModel(M, x, grad)


@dataclass
class NewtonSolve:
    """Where one projected Newton solve ended.

    theta (p,), theta_r; iterations: accepted steps; message: why it stopped; point: the
    factors at (theta, theta_r); ev: the gradient and Hessian there (exact when the solve
    converged; only the fractional term after a step budget; None when it stopped at a
    feasible point); model: the log-det Hessian model, to warm-start the next solve;
    feasible: the factors at (theta, 0) when the augmented Lagrangian's solve reached a theta
    where every A is positive definite without the regulariser.
    """

    theta: np.ndarray
    theta_r: float
    iterations: int
    message: str
    point: LaplacePoint
    ev: LaplaceEval | None
    model: LogdetModel | None
    feasible: LaplacePoint | None = None


def _variables(point: LaplacePoint) -> np.ndarray:
    """(p+1,) theta and theta_r."""
    return np.append(point.theta.cpu().numpy(), point.theta_r)


def _objective(
    point: LaplacePoint, ev: LaplaceEval, model: LogdetModel, q: int, penalty: Penalty, n: int
) -> tuple[float, np.ndarray, np.ndarray]:
    """(value, gradient (q,), Hessian (q, q)) of sum_n L_n - n (lam r + mu/2 r^2) in the
    first q of (theta, theta_r): theta_r is a variable when q = p + 1."""
    assert ev.hessian_fractional is not None
    hess = ev.hessian_fractional.cpu().numpy() - model.M
    grad = np.append(ev.grad.sum(0).cpu().numpy(), float(ev.grad_r.sum()))
    value = _penalised(point, q, penalty, n)
    if q == len(grad):
        r = point.theta_r
        grad[-1] -= n * (penalty.lam + penalty.mu * r)
        hess[-1, -1] -= n * penalty.mu
    return value, grad[:q], hess[:q, :q]


def _penalised(point: LaplacePoint, q: int, penalty: Penalty, n: int) -> float:
    if q == point.theta.shape[0]:
        return point.total
    r = point.theta_r
    return point.total - n * (penalty.lam * r + 0.5 * penalty.mu * r * r)


def newton_solve(
    G: Tensor,
    Hs: Tensor,
    start: LaplacePoint,
    free_r: bool,
    penalty: Penalty,
    config: IRLConfig,
    outer: int,
    trace: Trace,
    *,
    stop_when_feasible: bool = False,
    start_ev: LaplaceEval | None = None,
    model: LogdetModel | None = None,
    max_steps: int | None = None,
    margin: float = 0.0,
    r_floor: float = 0.0,
) -> NewtonSolve:
    """Maximise over theta >= 0 (and theta_r >= 0 when ``free_r``) from ``start``.

    ``start``: the factors at the first point, every A positive definite there (theta_r is
    held at start.theta_r unless ``free_r``). With ``stop_when_feasible`` (the augmented
    Lagrangian) each accepted iterate is also factored at theta_r = 0, and the solve stops at
    the first where every A is positive definite without the regulariser, and with a margin
    (-H - ``margin`` theta_r I positive definite too). ``r_floor``: a step lowers theta_r to
    no less than this fraction of its value. ``start_ev``: the derivatives at ``start`` (with
    at least the fractional Hessian term) when the caller has them; ``model``: the log-det
    Hessian model of an earlier solve at nearby points (its first iteration then needs no
    exact one). ``max_steps``: stop after this many accepted steps (default
    ``config.max_iter``, reported as not converged). ``outer`` labels the history entries.
    Advances ``trace.bar`` by one when done.
    """
    assert start.all_ok, "the Newton solve starts where every A is positive definite"
    n, p = G.shape[0], G.shape[1]
    q = p + 1 if free_r else p
    budget = config.max_iter if max_steps is None else max_steps
    point, iterations, feasible = start, 0, None
    message = f"iteration limit {config.max_iter} reached"
    ev = start_ev if start_ev is not None and start_ev.hessian_fractional is not None else None
    want_exact = model is None
    while True:
        x = _variables(point)
        if ev is None or (want_exact and ev.hessian_logdet is None):
            ev = laplace_derivatives(point, G, Hs, "full" if want_exact else "fractional")
        model = LogdetModel.exact(ev, x) if want_exact else model.updated(ev, x)
        if iterations >= budget:
            if max_steps is not None:
                message = f"{max_steps} Newton steps taken"
            break
        value, grad, hess = _objective(point, ev, model, q, penalty, n)
        P = -hess
        lower = -x[:q]
        if free_r:
            lower[-1] = -(1.0 - r_floor) * x[p]
        step = box_newton_step(P, grad, lower)
        gain = float(grad @ step)  # first-order gain of the full step, >= 0
        rounding = ROUNDING * max(abs(value), 1.0)
        relative = _relative_step(step, x[:q], P)
        if relative <= config.newton_tol or gain <= 1e-3 * rounding:
            if not want_exact:
                want_exact = True
                continue
            message = "Newton step below tolerance"
            break
        r_least = r_floor * x[p] if free_r else 0.0
        trial = _line_search(G, Hs, x, step, (value, gain, rounding), q, penalty, r_least)
        if trial is None:
            if not want_exact:
                want_exact = True
                continue
            message = "line search found no ascent (objective flat to rounding)"
            break
        point, ev, iterations = trial, None, iterations + 1
        want_exact = relative <= EXACT_BELOW
        _record(trace, point, outer)
        if stop_when_feasible and _may_be_feasible(point, margin):
            at_zero = point if point.theta_r == 0.0 else laplace_point(point.theta, G, Hs, 0.0)
            if at_zero.all_ok and margin > 0 and point.theta_r > 0:
                shifted = laplace_point(point.theta, G, Hs, -margin * point.theta_r)
                at_zero = at_zero if shifted.all_ok else shifted
            if at_zero.all_ok:
                feasible, ev = at_zero, None
                message = "every demonstration negative definite at theta_r = 0"
                break
    trace.bar.set_postfix(theta_r=f"{point.theta_r:.3g}", refresh=False)
    trace.bar.update(1)
    theta = point.theta.cpu().numpy()
    return NewtonSolve(theta, point.theta_r, iterations, message, point, ev, model, feasible)


def _may_be_feasible(point: LaplacePoint, margin: float) -> bool:
    """False when some A - (1 + margin) theta_r I is certainly not positive definite: the
    smallest eigenvalue of A is at most its smallest Cholesky pivot L_ii^2, so such a pivot
    settles it without another factorisation."""
    pivots = torch.diagonal(point.L, dim1=-2, dim2=-1).amin(-1) ** 2
    return bool((pivots > (1.0 + margin) * point.theta_r).all())


def _relative_step(step: np.ndarray, x: np.ndarray, P: np.ndarray) -> float:
    """max_j |step_j| / max(|x_j|, se_j), se_j = 1/sqrt(P_jj) the approximate standard error:
    scale-free, and meaningful for a weight near 0."""
    diag = np.diag(P)
    se = np.where(diag > 0, 1.0 / np.sqrt(np.where(diag > 0, diag, 1.0)), np.inf)
    size = np.maximum(np.abs(x), se)
    size = np.where(np.isfinite(size), size, float(np.abs(x).max()) or 1.0)
    return float((np.abs(step) / size).max())


def _line_search(
    G: Tensor,
    Hs: Tensor,
    x: np.ndarray,
    step: np.ndarray,
    at_x: tuple[float, float, float],
    q: int,
    penalty: Penalty,
    r_least: float = 0.0,
) -> LaplacePoint | None:
    """The factors at x + alpha step for the first alpha = 1, 1/2, ... where every A is
    positive definite and the Armijo condition holds (to rounding), then for alpha doubled
    while the objective keeps rising by at least ``EXTRAPOLATE`` of the straight-line gain
    (the quadratic model can be far too curved far from the optimum); None if no alpha works.

    x: (p+1,) theta and theta_r; step: (q,), for the first q of them (x + step >= 0); at_x:
    (objective, first-order gain of the full step, rounding of the objective) at x;
    r_least: the least theta_r a trial may have (the step floor of an augmented-Lagrangian
    round), kept by the projection of the extrapolated steps too.
    """
    n, p = G.shape[0], G.shape[1]
    value, gain, rounding = at_x

    def evaluate(alpha: float) -> tuple[LaplacePoint, float]:
        # x + alpha step >= 0 for alpha <= 1 (the clip removes rounding); beyond, the path is
        # projected on the box.
        trial_x = x.copy()
        trial_x[:q] = np.maximum(x[:q] + alpha * step, 0.0)
        if q > p:
            trial_x[p] = max(trial_x[p], r_least)
        trial = laplace_point(trial_x[:p], G, Hs, float(trial_x[p]))
        return trial, (_penalised(trial, q, penalty, n) if trial.all_ok else -math.inf)

    alpha = 1.0
    for _ in range(MAX_HALVINGS):
        trial, trial_value = evaluate(alpha)
        if trial_value >= value + ARMIJO * alpha * gain - rounding:
            break
        alpha *= 0.5
    else:
        return None
    while alpha >= 1.0 and alpha < MAX_EXTRAPOLATION:
        if trial_value - value < EXTRAPOLATE * alpha * gain:
            break
        further, further_value = evaluate(2.0 * alpha)
        if further_value <= trial_value:
            break
        trial, trial_value, alpha = further, further_value, 2.0 * alpha
    return trial


def _record(trace: Trace, point: LaplacePoint, outer: int) -> None:
    """History entry of an accepted step (see ``IRLResult.history``)."""
    entry = {
        "iteration": len(trace.history),
        "outer": outer,
        "log_likelihood": point.total,
        "theta": point.theta.cpu().tolist(),
        "theta_r": point.theta_r,
    }
    trace.history.append(entry)
    if trace.callback is not None:
        trace.callback(entry)
