"""Maximum-entropy IRL with the Laplace approximation: :func:`fit_irl` (Levine & Koltun 2012;
docs/method/irl.md).

Shapes as in :mod:`unpred.irl.likelihood`: G (N, p, D), Hs (N, p, D, D), theta (p,).

The fit, in order:
1. Screening (:mod:`unpred.irl.screening`): bad inputs raise; demonstrations that can never
   enter the likelihood are excluded and listed; a direction along which every
   demonstration is exactly optimal (G_n theta = 0 for every n, searched on the simplex)
   is reported as ``unbounded_in_scale`` instead of a huge theta.
2. The start: the best scale along ``IRLConfig.theta_init`` (closed form,
   :func:`unpred.irl.likelihood.best_scale`).
3. The regulariser (:mod:`unpred.irl.regulariser`): none, a fixed theta_r, or Levine's
   theta_r driven to 0 by an augmented Lagrangian; each solve a maximisation over
   theta >= 0 by ``IRLConfig.solver``: projected Newton (:mod:`unpred.irl.newton`, the
   default) or L-BFGS-B (:mod:`unpred.irl.bounded`).
4. After L-BFGS-B, a few projected Newton steps with the exact Hessian finish the job where it
   stops on a flat objective before the KKT residual is small (near-collinear features). The
   Hessian at the optimum (the Newton solver's last one) gives the standard errors
   (:mod:`unpred.irl.result`).
5. Exactly optimal demonstrations are caught a second time: an RMS Newton step |A^-1 g|
   (scale-free, in action units) below ``IRLConfig.optimal_step_tol``.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor
from tqdm.auto import tqdm

from unpred.irl.bounded import Penalty, Trace, solve_bounded, variable_scale
from unpred.irl.likelihood import (
    LaplaceEval,
    LaplacePoint,
    as_theta,
    best_scale,
    best_scale_at,
    combine,
    count_not_negative_definite,
    laplace_derivatives,
    laplace_hessian,
    laplace_point,
    laplace_value_and_grad,
)
from unpred.irl.newton import NewtonSolve, newton_solve
from unpred.irl.regulariser import (
    augmented_lagrangian,
    augmented_lagrangian_newton,
    smallest_regulariser,
    smallest_shift,
)
from unpred.irl.result import (
    IRLConfig,
    IRLResult,
    collinearity,
    kkt_residuals,
    standard_errors,
)
from unpred.irl.screening import (
    check_shapes,
    check_symmetric,
    null_direction,
    screen_demonstrations,
    summarise_hessians,
)
from unpred.utils.errors import ConfigError

log = logging.getLogger(__name__)


def fit_irl(
    G: Tensor,
    Hs: Tensor,
    config: IRLConfig | None = None,
    feature_names: Sequence[str] | None = None,
    callback: Callable[[dict[str, Any]], None] | None = None,
    *,
    label: str | None = None,
) -> IRLResult:
    """Maximum-likelihood theta >= 0 of the Laplace max-ent model (module docstring).

    Args:
        G: (N, p, D) per-feature gradients of each demonstration, float64, any device.
        Hs: (N, p, D, D) per-feature Hessians (symmetric).
        config: settings; None for the defaults.
        feature_names: p names for messages; default phi_0..phi_{p-1}.
        callback: called with each history entry (per solver iteration), e.g. to log it.
        label: names the fit (e.g. the reward model) in its progress bar, one step per
            solve; the bar shows only on an interactive terminal.

    Returns:
        IRLResult; bad demonstrations are excluded and listed, not NaN.
    """
    config = config or IRLConfig()
    names = list(feature_names) if feature_names is not None else None
    names = names or [f"phi_{j}" for j in range(G.shape[1] if G.ndim == 3 else 0)]
    check_shapes(G, Hs, names)
    if G.dtype != torch.float64 or Hs.dtype != torch.float64:
        log.warning("IRL inputs are %s/%s; computing in float64", G.dtype, Hs.dtype)
        G, Hs = G.to(torch.float64), Hs.to(torch.float64)
    n_total, p, d = G.shape
    direction = _initial_direction(config, p)

    summary = summarise_hessians(G, Hs)
    # The Newton solver starts from the factors along the direction; they also tell the
    # screening which demonstrations are negative definite there (one factorisation, not two).
    along = None
    if config.solver == "newton" and bool(summary.finite.all()):
        along = laplace_point(direction, G, Hs)
    keep, excluded = screen_demonstrations(
        G, Hs, as_theta(direction, G), summary=summary,
        ok_at_start=None if along is None else along.ok,
    )  # fmt: skip
    check_symmetric(summary, keep, names)
    if not bool(keep.all()):
        G, Hs, along = G[keep], Hs[keep], None
    base = dict(n_total=n_total, n_used=int(keep.sum()), excluded=excluded, feature_names=names)
    for e in excluded:
        log.info("demonstration %d excluded: %s", e["index"], e["reason"])
    if G.shape[0] == 0:
        return IRLResult(
            status="no_demonstrations",
            message="no demonstration can enter the fit",
            log_likelihood=math.nan,
            theta=[math.nan] * p,
            theta_r=math.nan,
            regularisation="none needed",
            **base,
        )

    null = null_direction(G, Hs, config.null_tol, hess_size=summary.feature_size(keep))
    if null is not None:
        return _unbounded(null, "g = 0 at every demonstration along this direction", base)

    if config.solver == "newton":
        # The best scale and the factors there from one factorisation along the direction.
        along = along if along is not None else laplace_point(direction, G, Hs)
        scale = best_scale_at(along)
        theta0, start = direction * scale, along.scaled(scale)
        n_reg0 = int((~start.ok).sum())
        solve = _newton_fixed if config.regularisation == "fixed" else _newton_augmented
    else:
        theta0, start = direction * best_scale(direction, G, Hs), None
        n_reg0 = count_not_negative_definite(theta0, G, Hs)
        solve = _solve_fixed if config.regularisation == "fixed" else _solve_augmented
    description = f"IRL {label}" if label else "IRL"
    with tqdm(desc=description, unit="solve", leave=False, disable=None) as bar:
        trace = Trace(history=[], callback=callback, bar=bar)
        run = solve(G, Hs, theta0, start, config, trace)
        return _finish(G, Hs, run, n_reg0, trace.history, config, base)


def _initial_direction(config: IRLConfig, p: int) -> np.ndarray:
    if config.theta_init is None:
        return np.ones(p)
    init = np.asarray(config.theta_init, dtype=float)
    if init.shape != (p,):
        raise ConfigError(f"irl.theta_init has {init.size} values for {p} features")
    return init


@dataclass
class _Run:
    """Where the solves ended: theta (p,), theta_r, where theta_r started, the method name;
    for the Newton solver also the gradient and Hessian at (theta, theta_r)."""

    theta: np.ndarray
    theta_r: float
    theta_r_initial: float
    method: str
    iterations: int
    outer: int
    message: str
    solver: str = "lbfgsb"
    ev: LaplaceEval | None = None


def _cannot_start(r: float, n_bad: int) -> ConfigError:
    return ConfigError(
        f"irl.theta_r = {r:g} leaves {n_bad} demonstrations not negative "
        "definite at the start; use regularisation=augmented_lagrangian or a larger theta_r"
    )


def _newton_run(
    solve: NewtonSolve, G: Tensor, Hs: Tensor, r0: float, method: str, iterations: int, outer: int
) -> _Run:
    """The run of a Newton solve, with the exact Hessian at its end for the diagnostics."""
    ev = solve.ev
    if ev is None or ev.hessian is None:  # stopped on its iteration limit
        ev = laplace_derivatives(solve.point, G, Hs, hessian="full")
    r = solve.theta_r
    return _Run(solve.theta, r, r0, method, iterations, outer, solve.message, "newton", ev)


def _newton_fixed(
    G: Tensor,
    Hs: Tensor,
    theta0: np.ndarray,
    start: LaplacePoint,
    config: IRLConfig,
    trace: Trace,
) -> _Run:
    """One projected Newton solve with theta_r held at ``config.theta_r``."""
    r = config.theta_r
    point = start if r == 0 else laplace_point(theta0, G, Hs, r)
    if not point.all_ok:
        raise _cannot_start(r, int((~point.ok).sum()))
    solve = newton_solve(G, Hs, point, False, Penalty(), config, 0, trace)
    return _newton_run(solve, G, Hs, r, "fixed", solve.iterations, 0)


def _newton_augmented(
    G: Tensor,
    Hs: Tensor,
    theta0: np.ndarray,
    start: LaplacePoint,
    config: IRLConfig,
    trace: Trace,
) -> _Run:
    """:func:`_solve_augmented` with projected Newton solves (:mod:`unpred.irl.newton`).

    The optimum at theta_r = 0 is unique (the likelihood is strictly concave there), so once
    any theta makes every demonstration negative definite without the regulariser, the exact
    solve from there finds the same optimum as from the end of a converged round.
    """
    if start.all_ok:
        solve = newton_solve(G, Hs, start, False, Penalty(), config, 0, trace)
        return _newton_run(solve, G, Hs, 0.0, "none needed", solve.iterations, 0)
    fail = ~start.ok
    _, A = combine(as_theta(theta0, G), G[fail], Hs[fail])
    r0 = 2.0 * smallest_shift(A, config.bisection_rel_tol)
    del A
    al, iterations, outer = augmented_lagrangian_newton(
        G, Hs, laplace_point(theta0, G, Hs, r0), config, trace
    )
    method = "augmented_lagrangian"
    if al.feasible is None:
        return _newton_run(al, G, Hs, r0, method, iterations, outer)
    # The best scale along the ray, in closed form, now that it exists.
    point = al.feasible.scaled(best_scale_at(al.feasible))
    solve = newton_solve(G, Hs, point, False, Penalty(), config, outer, trace)
    return _newton_run(solve, G, Hs, r0, method, iterations + solve.iterations, outer)


def _solve_fixed(
    G: Tensor,
    Hs: Tensor,
    theta0: np.ndarray,
    start: LaplacePoint | None,
    config: IRLConfig,
    trace: Trace,
) -> _Run:
    """One bound-constrained solve with theta_r held at ``config.theta_r``."""
    r = config.theta_r
    ev0 = laplace_value_and_grad(theta0, G, Hs, r)
    if not ev0.all_ok:
        raise _cannot_start(r, int((~ev0.ok).sum()))
    scale = variable_scale(theta0, G, Hs, r, False)
    theta, r, iterations, message = solve_bounded(
        G, Hs, theta0, r, False, Penalty(), scale, config, 0, trace
    )
    return _Run(theta, r, r, "fixed", iterations, 0, message)


def _solve_augmented(
    G: Tensor,
    Hs: Tensor,
    theta0: np.ndarray,
    start: LaplacePoint | None,
    config: IRLConfig,
    trace: Trace,
) -> _Run:
    """Levine's regulariser where the start needs it, driven to 0; then the exact solve."""
    r0 = 2.0 * smallest_regulariser(theta0, G, Hs, config.bisection_rel_tol)
    theta, r, iterations, outer, message = theta0, r0, 0, 0, ""
    if r0 > 0:
        theta, r, iterations, outer, message = augmented_lagrangian(
            G, Hs, theta0, r0, config, trace
        )
    if r == 0:
        if r0 > 0:  # the best scale along the ray, in closed form, now that it exists
            theta = theta * best_scale(theta, G, Hs)
        scale = variable_scale(theta, G, Hs, 0.0, False)
        theta, r, its, message = solve_bounded(
            G, Hs, theta, 0.0, False, Penalty(), scale, config, outer, trace
        )
        iterations += its
    method = "none needed" if r0 == 0 else "augmented_lagrangian"
    return _Run(theta, r, r0, method, iterations, outer, message)


def _unbounded(direction: np.ndarray, why: str, base: dict[str, Any]) -> IRLResult:
    message = (
        "likelihood unbounded in the scale of theta (demonstrations exactly optimal: " + why + ")"
    )
    log.warning(message)
    return IRLResult(
        status="unbounded_in_scale",
        message=message,
        log_likelihood=math.inf,
        theta=[float(v) for v in direction],
        theta_r=0.0,
        regularisation="none needed",
        **base,
    )


def _newton_polish(
    G: Tensor,
    Hs: Tensor,
    theta: np.ndarray,
    r: float,
    config: IRLConfig,
    max_steps: int = 8,
    at_theta: LaplaceEval | None = None,
) -> tuple[np.ndarray, LaplaceEval, np.ndarray, int]:
    """Projected Newton steps with the exact Hessian, after L-BFGS-B.

    L-BFGS-B stops once the objective no longer changes in its 14th digit; with near-collinear
    features (an ill-conditioned information matrix) the gradient can then still be above
    ``kkt_tol``. Newton steps on the free weights (theta_j > 0 or dL/dtheta_j > 0), projected
    onto theta >= 0 and halved until the likelihood does not fall, remove that.
    ``at_theta``: the gradient and Hessian at theta when the caller has them.

    Returns (theta, its LaplaceEval, its Hessian (p+1, p+1), steps taken).
    """
    n, p = G.shape[0], G.shape[1]
    if at_theta is not None and at_theta.hessian is not None:
        ev, hess = at_theta, at_theta.hessian.cpu().numpy()
    else:
        ev = laplace_value_and_grad(theta, G, Hs, r)
        hess = laplace_hessian(theta, G, Hs, r).cpu().numpy()
    value, steps = float(ev.value.sum()), 0
    for _ in range(max_steps):
        grad = ev.grad.sum(0).cpu().numpy()
        kkt = kkt_residuals(theta, grad, n)[1]
        if kkt <= 1e-3 * config.kkt_tol:
            break
        free = (theta > 0) | (grad > 0)
        step = np.zeros(p)
        try:
            step[free] = -np.linalg.solve(hess[:p, :p][np.ix_(free, free)], grad[free])
        except np.linalg.LinAlgError:
            break
        alpha, accepted = 1.0, None
        for _ in range(30):
            trial = np.maximum(theta + alpha * step, 0.0)
            ev_t = laplace_value_and_grad(trial, G, Hs, r)
            if ev_t.all_ok:
                value_t = float(ev_t.value.sum())
                kkt_t = kkt_residuals(trial, ev_t.grad.sum(0).cpu().numpy(), n)[1]
                # Near the optimum the value is flat to rounding: accept what does not lower it
                # beyond that and brings the gradient down.
                if value_t >= value - 1e-13 * abs(value) and (value_t > value or kkt_t < kkt):
                    accepted = (trial, ev_t, value_t)
                    break
            alpha *= 0.5
        if accepted is None:
            break
        theta, ev, value = accepted
        hess = laplace_hessian(theta, G, Hs, r).cpu().numpy()
        steps += 1
    return theta, ev, hess, steps


def _finish(
    G: Tensor,
    Hs: Tensor,
    run: _Run,
    n_reg0: int,
    history: list[dict[str, Any]],
    config: IRLConfig,
    base: dict[str, Any],
) -> IRLResult:
    """Diagnostics at the optimum: KKT, standard errors, collinearity, exact optimality."""
    n, p, d = G.shape
    theta, r, method, outer = run.theta, run.theta_r, run.method, run.outer
    ev = run.ev if run.ev is not None else laplace_value_and_grad(theta, G, Hs, r)
    step_rms = float(torch.sqrt((ev.newton_step**2).mean() / d))
    # With theta_r > 0 the likelihood is bounded in scale; a small step there means theta -> 0.
    if r == 0 and step_rms <= config.optimal_step_tol:
        direction = theta / (np.linalg.norm(theta) or 1.0)
        why = (
            f"RMS distance to the local optimum {step_rms:.2g} at "
            f"|theta| = {np.linalg.norm(theta):.3g}"
        )
        result = _unbounded(direction, why, base)
        result.newton_step_rms = step_rms
        result.solver = run.solver
        return result
    # The Newton solver's stopping test is stricter than the polish's: it needs none.
    polish_steps = 0 if run.solver == "newton" else 8
    theta, ev, hessian, newton_steps = _newton_polish(
        G, Hs, theta, r, config, polish_steps, at_theta=run.ev
    )
    grad_sum = ev.grad.sum(0).cpu().numpy()
    kkt, kkt_scaled = kkt_residuals(theta, grad_sum, n)
    se, at_bound, info_free, covariance = standard_errors(theta, hessian)
    cos, condition, pairs, warning = collinearity(G, info_free, config)
    converged = ev.all_ok and kkt_scaled <= config.kkt_tol
    status = "converged" if converged else "not_converged"
    # At theta_r = 0, ev's factors are those of H itself.
    n_not_nd = int((~ev.ok).sum()) if r == 0 else count_not_negative_definite(theta, G, Hs)
    stuck = method == "augmented_lagrangian" and r > 0
    if stuck and converged:
        status = "regularised"
    if run.solver == "newton":
        steps = f"{run.iterations} Newton iterations ({run.message})"
    else:
        steps = f"{run.iterations} L-BFGS-B iterations ({run.message})"
    text = f"{status} after {steps} and {newton_steps} Newton steps; theta_r = {r:.3g} ({method})"
    if stuck:
        text += (
            f"; theta_r could not be driven to 0 in {outer} rounds: no theta >= 0 found makes "
            f"all demonstrations negative definite at once ({n_not_nd} are not at this theta)"
        )
    if warning:
        text += (
            "; near-collinear features: "
            + ", ".join(
                f"{base['feature_names'][i]}~{base['feature_names'][j]} ({c:.3f})"
                for i, j, c in pairs
            )
            + f" (information condition {condition:.3g})"
        )
    log.info("IRL %s", text)
    return IRLResult(
        status=status,
        message=text,
        log_likelihood=float(ev.value.sum()),
        theta=[float(v) for v in theta],
        theta_r=float(r),
        regularisation=method,
        theta_r_initial=float(run.theta_r_initial),
        iterations=run.iterations,
        outer_iterations=outer,
        newton_steps=newton_steps,
        kkt_residual=kkt,
        kkt_residual_scaled=kkt_scaled,
        n_regularised_initial=n_reg0,
        n_not_negative_definite=n_not_nd,
        standard_errors=se,
        covariance=covariance,
        at_bound=at_bound,
        gradient_cosine=cos.tolist(),
        information_condition=condition,
        collinear=pairs,
        collinearity_warning=warning,
        newton_step_rms=step_rms,
        history=history,
        solver=run.solver,
        **base,
    )
