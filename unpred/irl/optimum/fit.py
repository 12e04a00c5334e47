"""The maximum-likelihood theta >= 0 of the Laplace model at the planner's optimum:
:func:`fit_optimum` (docs/method/optimum.md).

Notation as in :mod:`unpred.irl.optimum.likelihood`: N scenarios, p features, theta (p,).
The outer solver is projected Fisher scoring with a secant correction; the planner is the
inner solver.

Why Fisher scoring: every evaluation of the likelihood re-plans all N scenarios, so the count
of outer iterations is what costs. The Fisher information I = sum_n I_n is positive
semidefinite by construction (a sum of Gram matrices), comes with the score at little extra
cost, is the expected curvature of this Gaussian likelihood and gives the standard errors at
the end. Where the observed curvature differs from it (few scenarios, strongly non-quadratic
features: factors of 2 seen at N = 60), plain scoring converges only linearly, so by default
the curvature is I + S with S learnt from the steps by NL2SOL's structured secant update
(``curvature``); S is used only while I + S is positive definite. A quasi-Newton method
without I (L-BFGS-B) would need tens of iterations, each with line-search re-plans.

One start, from theta_0:
1. Plans at theta_0 (``initial_plans``: by default, per scenario, the better by L_n of the
   planner's own plan and the local optimum the planner's L-BFGS reaches from the
   demonstration; a scenario has several local optima, and the planner's starts may pick one
   far from the demonstration's), polished by Newton; theta_0 rescaled to its best scale in
   closed form (u* does not depend on the scale).
2. Repeat: scores and Fisher at theta; free weights F = {theta_j > 0 or dL/dtheta_j > 0};
   step d_F = (I + S)_FF^-1 grad_F (0 elsewhere); stop when the plain Fisher step
   I_FF^-1 grad_F is below ``step_tol`` standard errors in every weight. With ``curvature``
   "bhhh*", I is the outer product of the scores throughout (the exact Fisher information is
   computed once, at the end, for the standard errors). Otherwise try
   theta + t d projected on theta >= 0 for t = 1, 1/2, ..., planning warm from the current
   plans moved by their first-order change du*/dtheta, until sum_n L_n over the scenarios
   used at both points rises by at least ``sufficient_increase`` t grad^T d and no plan moved
   by more than ``switch_distance`` (a switch of local optimum, where the likelihood jumps;
   after ``switch_halvings`` halvings a switching step is taken too, counted, and S reset);
   rescale to the best scale.
3. With ``initial_plans`` = "best", once a round has stopped, plans nearer their
   demonstrations are looked for again (the planner's L-BFGS from each demonstration) and
   swapped in where L_n is higher; then step 2 again, for at most ``branch_rounds`` rounds.
   A fit from a start whose plans are on wrong branches otherwise stops at a worse local
   maximum (the gradient cannot see other branches).
4. With ``cold_check``, plan cold once more at the final theta and count the scenarios whose
   continued plan is not the planner's own there (a diagnostic: continuation, and the
   initial plans, can be on another branch of local optima than the planner's starts).
The likelihood is not concave in theta: a second start (``extra_start``) runs the same way and
the start with the higher likelihood (over the scenarios both use) is kept; both are
reported.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import Tensor

from unpred.data.scenarios import ScenarioBatch
from unpred.irl.optimum.likelihood import best_scale
from unpred.irl.optimum.objective import OptimumObjective, OptimumPoint
from unpred.irl.optimum.planning import switched
from unpred.irl.optimum.result import OptimumConfig, OptimumResult
from unpred.irl.result import kkt_residuals, standard_errors
from unpred.planning.planner import PlannerConfig
from unpred.reward.features import FeatureConfig, FeatureNormaliser
from unpred.utils.errors import ConfigError

log = logging.getLogger(__name__)


@dataclass
class StartRun:
    """Where one start ended: its final point, counts and history."""

    name: str
    theta_start: list[float]
    point: OptimumPoint
    iterations: int
    status: str
    message: str
    step_se: float
    n_switched: int
    history: list[dict[str, Any]] = field(default_factory=list)
    cold: OptimumPoint | None = None  # cold plans at the final theta (``cold_check``)
    n_cold_differs: int = 0


def _best_scale(point: OptimumPoint) -> float:
    return best_scale(point.q, point.used, point.actions.shape[1] * 2)


def secant_correction(correction: Tensor, s: Tensor, y: Tensor, info: Tensor) -> Tensor:
    """The correction S (p, p) of the Fisher information after a step, so that the curvature
    I + S satisfies the secant condition (I + S) s = y (the structured update of NL2SOL,
    Dennis, Gay & Welsch 1981).

    s: (p,) the step in theta; y: (p,) minus the change of the summed score along it; info:
    (p, p) the Fisher information at the new point. S is first shrunk by NL2SOL's sizing
    factor min(1, |s^T y#| / |s^T S s|), y# = y - I s. A pair with s^T y <= 0 (no concave
    curvature along s) leaves S as it is.
    """
    ys = float(y @ s)
    if not ys > 1e-12 * float(y.norm() * s.norm()):
        return correction
    y_sharp = y - info @ s
    curved = float(s @ correction @ s)
    if curved != 0.0:
        correction = correction * min(1.0, abs(float(s @ y_sharp)) / abs(curved))
    r = y_sharp - correction @ s
    update = (torch.outer(r, y) + torch.outer(y, r)) / ys - float(r @ s) * torch.outer(y, y) / ys**2
    return correction + update


def uses_fisher(config: OptimumConfig) -> bool:
    """Whether the outer steps use the exact Fisher information (else the BHHH product)."""
    return config.curvature in ("fisher_secant", "fisher")


def outer_curvature(point: OptimumPoint) -> Tensor:
    """The summed curvature (p, p) of the outer step at ``point``: its Fisher information
    where it was computed, else the BHHH product sum_n g_n g_n^T of the used scenarios'
    scores g_n (N, p), which estimates it (it is the covariance of the score under the model,
    and N >> p)."""
    if point.fisher is not None:
        return point.fisher.sum(0)
    scores = point.grad[point.used]
    return scores.T @ scores


def fisher_step_size(theta: Tensor, grad: Tensor, info: Tensor) -> float:
    """max_j |(I_FF^-1 grad_F)_j| / se_j over the free weights: how far, in standard errors,
    a Fisher-scoring step would move theta (p,); grad (p,), info (p, p). 0 with no free
    weight, inf where I is singular."""
    step, se, free = ascent_step(theta, grad, info)
    if not bool(free.any()):
        return 0.0
    return float((step[free].abs() / se[free]).max())


def ascent_step(
    theta: Tensor, grad: Tensor, info: Tensor, correction: Tensor | None = None
) -> tuple[Tensor, Tensor, Tensor]:
    """Projected scoring step on theta >= 0 with the curvature I (+ S where given and positive
    definite on the free weights).

    theta, grad: (p,); info: (p, p) summed Fisher information; correction: (p, p) S. Returns
    (step (p,), standard errors (p,) of the free weights from I alone (inf where I is
    singular, nan for weights held at 0), free (p,) bool). Free: theta_j > 0 or
    dL/dtheta_j > 0; the others do not move.
    """
    free = (theta > 0) | (grad > 0)
    step = torch.zeros_like(theta)
    se = torch.full_like(theta, math.nan)
    idx = torch.nonzero(free).flatten()
    if idx.numel() == 0:
        return step, se, free
    block = info[idx][:, idx]
    try:
        cov = torch.linalg.inv(block)
        se[idx] = torch.sqrt(torch.clamp(torch.diagonal(cov), min=0.0))
    except torch.linalg.LinAlgError:
        cov = None
        se[idx] = math.inf
    curvature = block
    if correction is not None:
        corrected = block + correction[idx][:, idx]
        if bool(torch.linalg.cholesky_ex(corrected)[1] == 0):
            curvature = corrected
    if curvature is block and cov is not None:
        step[idx] = cov @ grad[idx]
    else:
        step[idx] = torch.linalg.lstsq(curvature, grad[idx]).solution
    return step, se, free


def _summary(point: OptimumPoint) -> dict[str, Any]:
    return {
        "theta": point.theta.tolist(),
        "log_likelihood": point.log_likelihood(),
        "n_used": int(point.used.sum()),
        "n_saddle": int((point.converged & ~point.strict).sum()),
        "n_not_converged": int((~point.converged).sum()),
    }


def run_start(
    objective: OptimumObjective,
    theta0: Tensor,
    name: str,
    callback: Callable[[dict[str, Any]], None] | None = None,
) -> StartRun:
    """Fisher scoring from ``theta0`` (module docstring)."""
    config = objective.config
    point = initial_point(objective, theta0)
    if not bool(point.used.any()):
        point.derivatives = None
        why = "no plan at the start is a converged strict maximum"
        return StartRun(name, theta0.tolist(), point, 0, "no_demonstrations", why, math.nan, 0)
    exact = uses_fisher(config)
    p = point.theta.shape[0]
    if not exact and int(point.used.sum()) <= p:
        # The outer product of n_used <= p scores is singular: the Fisher information instead.
        exact = True
    point = objective.differentiate(point.rescaled(_best_scale(point)), fisher=exact)
    history: list[dict[str, Any]] = []
    n_switched, iterations, rounds = 0, 0, 0
    first = 1.0  # the first step length a line search tries
    while True:
        correction = torch.zeros(p, p, dtype=torch.float64)
        if config.curvature in ("fisher", "bhhh"):
            correction = None
        status, message, step_se = "not_converged", "maximum iterations", math.inf
        for round_iteration in range(config.max_iter + 1):
            grad, info = point.grad.sum(0), outer_curvature(point)
            step, se, _ = ascent_step(point.theta, grad, info, correction)
            # Convergence is judged on the plain Fisher step: a secant correction learnt
            # across a kink of the likelihood could make the corrected steps small far from
            # the maximum.
            step_se = fisher_step_size(point.theta, grad, info)
            entry = {"iteration": iterations, "start": name, "round": rounds,
                     **_summary(point), "step_se": step_se}  # fmt: skip
            history.append(entry)
            if callback is not None:
                callback(entry)
            if step_se < config.step_tol:
                status, message = "converged", f"step below {config.step_tol:g} standard errors"
                break
            if round_iteration == config.max_iter:
                break
            accepted, t, trials, jumps = _line_search(
                objective, point, step, float(grad @ step), first
            )
            if accepted is None:
                message = f"no increase along the step after {config.max_halvings} halvings"
                break
            n_switched += jumps
            if jumps:
                log.info("%s start, iteration %d: %d plans switched local optimum", name,
                         iterations + 1, jumps)  # fmt: skip
            history[-1].update(step_length=t, trials=trials, n_switched=jumps)
            if config.step_growth is not None:
                # Far from the maximum the scoring step overshoots by a similar factor from one
                # iteration to the next, and every trial re-plans N scenarios: start the next
                # search near the length that was accepted here.
                first = min(1.0, config.step_growth * t)
            previous = point
            point = objective.differentiate(accepted.rescaled(_best_scale(accepted)), fisher=exact)
            iterations += 1
            if correction is not None:
                if jumps:  # the likelihood jumped with those plans: no curvature to learn from
                    correction.zero_()
                else:
                    correction = secant_correction(
                        correction,
                        point.theta - previous.theta,
                        previous.grad.sum(0) - point.grad.sum(0),
                        outer_curvature(point),
                    )
        if config.initial_plans != "best" or rounds >= config.branch_rounds:
            break
        merged, swapped = nearer_branches(objective, point)
        if not swapped:
            break
        rounds += 1
        history[-1].update(branches_swapped=swapped)
        log.info("%s start: %d plans moved to the branch nearer their demonstration", name,
                 swapped)  # fmt: skip
        point = objective.differentiate(merged.rescaled(_best_scale(merged)), fisher=exact)
        first = 1.0  # other plans, another piece of the likelihood: the full step first
    return StartRun(name, theta0.tolist(), point, iterations, status, message, step_se,
                    n_switched, history)  # fmt: skip


def _line_search(
    objective: OptimumObjective,
    point: OptimumPoint,
    step: Tensor,
    slope: float,
    first: float = 1.0,
) -> tuple[OptimumPoint | None, float, int, int]:
    """(accepted point or None, step length, trials, plans switched) along ``step`` (p,),
    trying the lengths ``first``, ``first`` / 2, ..."""
    config = objective.config
    t, jumps = first, 0
    for halving in range(config.max_halvings + 1):
        trial_theta = torch.clamp(point.theta + t * step, min=0.0)
        trial = objective.at(trial_theta, init=point.predicted_actions(trial_theta))
        common = point.used & trial.used
        gain = trial.log_likelihood(common) - point.log_likelihood(common)
        moved = switched(objective.scene, point.actions, trial.actions, config.switch_distance)
        jumps = int((moved & common).sum())
        # A step that makes plans jump leaves the smooth piece of the likelihood the scores
        # describe: shorter steps first, a jump only where they all jump too.
        smooth = jumps == 0 or halving >= config.switch_halvings
        if gain >= config.sufficient_increase * t * slope and bool(common.any()) and smooth:
            return trial, t, halving + 1, jumps
        del trial  # its kept derivatives are not needed while the next trial is planned
        t *= 0.5
    return None, t, config.max_halvings + 1, jumps


def nearer_branches(objective: OptimumObjective, point: OptimumPoint) -> tuple[OptimumPoint, int]:
    """``point`` with each plan replaced by the local optimum the planner's L-BFGS reaches
    from the scenario's demonstration where that has the higher L_n (or the plan is not
    used); the count of replaced plans. The likelihood at theta can only rise."""
    near = objective.at(point.theta, init=objective.demonstrations, lbfgs_first=True)
    margin = 1e-9 * point.value.abs().clamp_min(1.0)
    better = near.used & (~point.used | (near.value > point.value + margin))
    swapped = int(better.sum())
    near.derivatives = None
    if not swapped:
        return point, 0
    point.derivatives = None  # the merged plans are evaluated afresh
    actions = torch.where(better[:, None, None], near.actions, point.actions)
    converged = torch.where(better, near.converged, point.converged)
    return objective.evaluate(point.theta, actions, converged), swapped


def initial_point(objective: OptimumObjective, theta: Tensor) -> OptimumPoint:
    """The plans a start begins from (``initial_plans``): the planner's own, the planner's
    L-BFGS from each demonstration, or per scenario the better of the two by L_n."""
    how = objective.config.initial_plans
    if how == "demonstration":
        return objective.at(theta, init=objective.demonstrations, lbfgs_first=True)
    own = objective.at(theta)
    if how == "planner":
        return own
    merged, swapped = nearer_branches(objective, own)
    log.info("start plans: %d of %d from the branch nearer the demonstration", swapped,
             objective.n)  # fmt: skip
    return merged


def _start_directions(theta_init: Tensor, config: OptimumConfig) -> list[tuple[str, Tensor]]:
    starts = [("given", theta_init)]
    if config.extra_start == "uniform":
        uniform = torch.ones_like(theta_init)
        cosine = float(theta_init @ uniform / (theta_init.norm() * uniform.norm()))
        if cosine < 1.0 - 1e-12:
            starts.append(("uniform", uniform))
    return starts


def fit_optimum(
    scene: ScenarioBatch,
    features: Sequence[str],
    feature_config: FeatureConfig,
    normaliser: FeatureNormaliser,
    theta_init: Tensor | np.ndarray | Sequence[float],
    config: OptimumConfig | None = None,
    planner: PlannerConfig | None = None,
    callback: Callable[[dict[str, Any]], None] | None = None,
) -> OptimumResult:
    """Maximum-likelihood theta >= 0 of the Laplace model at the planner's optimum.

    Args:
        scene: N scenarios; their ego actions (N, K, 2) are the demonstrations.
        features: the p feature names, in the order of theta.
        feature_config, normaliser: the features' hyperparameters and normalisation.
        theta_init: (p,) >= 0 start, e.g. the paper's estimate (``fit_irl``'s theta).
        config: settings; None for the defaults.
        planner: the planner's settings for the cold plans and the warm L-BFGS; None for the
            defaults.
        callback: called with each history entry.

    Returns:
        OptimumResult (method "optimum").
    """
    config = config or OptimumConfig()
    planner = planner or PlannerConfig()
    features = tuple(features)
    theta_init = torch.as_tensor(theta_init, dtype=torch.float64).reshape(-1)
    if theta_init.shape != (len(features),):
        raise ConfigError(
            f"theta_init has {theta_init.numel()} values for {len(features)} features"
        )
    finite = bool(torch.isfinite(theta_init).all())
    if not finite or bool((theta_init < 0).any()) or float(theta_init.sum()) <= 0:
        raise ConfigError(f"theta_init must be finite, >= 0, not all 0: {theta_init.tolist()}")
    tick = time.perf_counter()
    objective = OptimumObjective(scene, features, feature_config, normaliser, config, planner)
    runs = [
        run_start(objective, theta0, name, callback)
        for name, theta0 in _start_directions(theta_init, config)
    ]
    if config.cold_check:
        for run in runs:
            if run.status != "no_demonstrations":
                cold_check(objective, run)
    kept = _pick(runs)
    if kept.point.fisher is None and kept.status != "no_demonstrations":
        # The standard errors need the exact Fisher information: once, at the estimate.
        kept.point = objective.differentiate(kept.point, fisher=True)
    timing = {**objective.timing.as_dict(), "total": time.perf_counter() - tick}
    return _result(objective, runs, kept, features, timing)


def cold_check(objective: OptimumObjective, run: StartRun) -> None:
    """Plan cold at the run's final theta (the planner's own starts, as the pipeline does)
    and count the plans that differ from the continued ones by more than
    ``switch_distance``: continuation can leave the branch the planner would pick."""
    cold = objective.at(run.point.theta)
    cold.derivatives = None  # kept for its counts and likelihood only
    moved = switched(
        objective.scene, run.point.actions, cold.actions, objective.config.switch_distance
    )
    run.cold = cold
    run.n_cold_differs = int((moved & run.point.used).sum())
    if run.n_cold_differs:
        log.warning(
            "%s start: %d of %d continued plans differ from the planner's own at the final theta",
            run.name,
            run.n_cold_differs,
            int(run.point.used.sum()),
        )


def _pick(runs: list[StartRun]) -> StartRun:
    """The run with the higher likelihood over the scenarios every run uses."""
    usable = [r for r in runs if r.status != "no_demonstrations"] or runs
    common = usable[0].point.used.clone()
    for r in usable[1:]:
        common &= r.point.used
    return max(usable, key=lambda r: r.point.log_likelihood(common))


def _result(
    objective: OptimumObjective,
    runs: list[StartRun],
    kept: StartRun,
    features: tuple[str, ...],
    timing: dict[str, float],
) -> OptimumResult:
    point = kept.point
    n_total = objective.n
    p = len(features)
    starts = [
        {
            "start": r.name,
            "theta_start": r.theta_start,
            **_summary(r.point),
            "iterations": r.iterations,
            "status": r.status,
            "message": r.message,
            "n_switched": r.n_switched,
            "log_likelihood_cold": r.cold.log_likelihood() if r.cold is not None else math.nan,
            "n_cold_differs": r.n_cold_differs,
            "kept": r is kept,
        }
        for r in runs
    ]
    history = [entry for r in runs for entry in r.history]
    saddle = point.converged & ~point.strict
    reasons = ((~point.converged, "plan not converged"), (saddle, "plan not a strict maximum"))
    excluded = [
        {"index": int(i), "reason": reason}
        for mask, reason in reasons
        for i in torch.nonzero(mask).flatten().tolist()
    ]
    n_saddle = int(saddle.sum())
    n_used = int(point.used.sum())
    base = dict(
        method="optimum",
        regularisation="none",
        theta_r=0.0,
        n_total=n_total,
        n_used=n_used,
        excluded=excluded,
        n_saddle=n_saddle,
        n_not_converged=int((~point.converged).sum()),
        n_not_negative_definite=n_saddle,
        feature_names=list(features),
        starts=starts,
        history=history,
        timing=timing,
        iterations=kept.iterations,
        n_switched=kept.n_switched,
        n_cold_differs=kept.n_cold_differs,
        log_likelihood_cold=kept.cold.log_likelihood() if kept.cold is not None else math.nan,
        step_se=kept.step_se,
    )
    if kept.status == "no_demonstrations":
        return OptimumResult(status=kept.status, message=kept.message, log_likelihood=math.nan,
                             theta=[math.nan] * p, **base)  # fmt: skip
    theta = point.theta.numpy()
    grad = point.grad.sum(0).numpy()
    info = point.fisher.sum(0).numpy()
    kkt, kkt_scaled = kkt_residuals(theta, grad, n_used)
    base["score"] = [float(v) for v in grad]
    base["scores"] = point.grad[point.used].tolist()
    hessian = np.zeros((p + 1, p + 1))
    hessian[:p, :p] = -info
    se, at_bound, info_free, covariance = standard_errors(theta, hessian)
    condition = math.nan
    if info_free.size:
        d = np.sqrt(np.clip(np.diag(info_free), 1e-300, None))
        eig = np.linalg.eigvalsh(info_free / np.outer(d, d))
        condition = float(eig[-1] / eig[0]) if eig[0] > 0 else math.inf
    residual = (objective.demonstrations - point.actions)[point.used]
    rms = float(residual.pow(2).mean().sqrt()) if n_used else math.nan
    message = kept.message
    if len(runs) > 1:
        message += f" (kept the {kept.name} start of {len(runs)})"
    return OptimumResult(
        status=kept.status,
        message=message,
        log_likelihood=point.log_likelihood(),
        theta=[float(v) for v in theta],
        kkt_residual=kkt,
        kkt_residual_scaled=kkt_scaled,
        standard_errors=se,
        covariance=covariance,
        at_bound=at_bound,
        information_condition=condition,
        collinearity_warning=bool(condition > 1e8),
        newton_step_rms=rms,
        fisher=info.tolist(),
        **base,
    )
