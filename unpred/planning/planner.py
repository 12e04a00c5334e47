"""Plan lane changes under a learned reward: argmax_u R(u) for every scenario at once
(docs/method/planner.md).

Notation: N scenarios, K steps, state x = (x, y, psi) [3], action u = (v, omega) [2]. For each
scenario, from its x_0 and with its neighbours replayed as recorded,

    u* = argmax_{u in R^(K x 2)}  R(u) = sum_k theta^T phi(x_{k+1}, u_k),   x_{k+1} = f(x_k, u_k)

is found by the batched optimisers of :mod:`unpred.planning.optimisers`
(L-BFGS by default, damped exact
Newton as an option) on the flattened actions (N, 2K). Every scenario has its own line search
and stopping test and stops moving once converged. Lane changes are badly conditioned (the
turn rates move the positions through a double sum), so after ``precondition_after`` plain
iterations each scenario's L-BFGS takes its exact Hessian (``ScenarioObjective.hessian``) as
its metric. The scenarios that L-BFGS still leaves short of the tolerance after ``max_iter``
iterations are finished by damped Newton with the exact Hessian (``polish_iter``);
``PlanResult.polished`` says which.

Starts (``PlannerConfig.starts``), all neutral (none uses the human's actions after u_0):
- "initial_speed": v = the ego's initial speed ``scene.ego_actions[:, 0, 0]``, omega = 0
(docs/method/planner.md)
- "desired_speed": v = ``scene.desired_speed``, the neighbours' mean speed, omega = 0
- "target_lane_speed": v = mean recorded speed of the target-lane neighbours over the window
  (the desired speed where the target lane is empty), omega = 0
With several starts all of them are optimised in one batch, and each scenario keeps the start
with the best reward among those that converged (the best reward overall if none did).
``plan(..., init=)`` starts from given actions instead (a warm start).
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from torch import Tensor

from unpred.data.scenarios import NEIGHBOUR_SLOTS, ScenarioBatch
from unpred.planning.optimisers import (
    LINE_SEARCHES,
    Hessian,
    OptimResult,
    Status,
    autograd_hessian,
    lbfgs_maximise,
    newton_maximise,
)
from unpred.reward.derivatives import feature_derivatives
from unpred.reward.dynamics import rollout
from unpred.reward.features import StepContext, feature_indices, features_at, step_context
from unpred.reward.linear import LinearReward
from unpred.utils.errors import ConfigError

log = logging.getLogger(__name__)

METHODS = ("lbfgs", "newton")
GRAD_TESTS = ("weights", "relative")
HESSIANS = ("assembly", "autograd")
PRECONDITIONERS = ("hessian", "identity")
HESSIAN_BLOCK = 128
"""Rows per call of the assembled Hessian (p (2K)^2 float64 each: 1.1 MB at K = 70, p = 7)."""
TARGET_SLOTS = tuple(i for i, name in enumerate(NEIGHBOUR_SLOTS) if name.startswith("target"))


def _initial_speed(scene: ScenarioBatch) -> Tensor:
    return scene.ego_actions[:, 0, 0]


def _desired_speed(scene: ScenarioBatch) -> Tensor:
    return scene.desired_speed


def _target_lane_speed(scene: ScenarioBatch) -> Tensor:
    slots = list(TARGET_SLOTS)
    mask = scene.neighbour_mask[:, slots].to(scene.neighbour_speed.dtype)
    total = (scene.neighbour_speed[:, slots] * mask).sum(dim=(1, 2))
    count = mask.sum(dim=(1, 2))
    return torch.where(count > 0, total / count.clamp_min(1.0), scene.desired_speed)


INIT_START = "init"
"""``PlanResult.starts`` of a plan from caller-given initial actions (``plan(..., init=)``)."""

STARTS: dict[str, Callable[[ScenarioBatch], Tensor]] = {
    "initial_speed": _initial_speed,
    "desired_speed": _desired_speed,
    "target_lane_speed": _target_lane_speed,
}
"""Start name -> the constant speed (N,) it drives at (with zero turn rate)."""


@dataclass(frozen=True)
class PlannerConfig:
    """How to maximise the reward; defaults suit K = 70 highway lane changes.

    - method: "lbfgs" (default) or "newton" (damped exact Newton)
    - max_iter: iterations per scenario of the main method
    - polish_iter: damped-Newton iterations (exact Hessian) for the scenarios L-BFGS leaves
      short of grad_tol after max_iter; 0 turns this off
    - history: L-BFGS (s, y) pairs per scenario
    - preconditioner: "hessian" (default): after precondition_after iterations a scenario's
      L-BFGS takes its exact Hessian, damped to be negative definite, as the initial inverse
      Hessian H0, renewed every precondition_every iterations (0: once). Lane changes are so
      badly conditioned (the turn rates act on positions through a double sum) that plain
      L-BFGS, like scipy's L-BFGS-B, needs hundreds to thousands of iterations; preconditioned,
      they converge a few iterations later. "identity": plain L-BFGS (H0 = gamma I), the former
      planner.
    - precondition_after: plain L-BFGS iterations first (50), enough to settle which local
      optimum (pass or fall back) the neutral start leads to before Newton-like steps are taken
    - precondition_every: iterations between Hessians of a scenario still running (25)
    - grad_tol: stop a scenario once |dR/du|_inf <= grad_tol * scale, the scale set by grad_test
    - grad_test: "weights" (default): scale = sum_j |theta_j|, how much one step's reward varies
      over the training range of the features (min-max normalised, each spans [0, 1] there).
      It leaves out the normaliser's constant offset, which makes up most of |R| (about 650
      of the 7-feature reward), and scales with theta as R does, so the plans do not depend
      on either. "relative": scale = max(1, |R|), the former test, which an offset loosens.
    - hessian: how the preconditioner and Newton (the polish, or method "newton") get the
      exact Hessian: "assembly" (default), the chain rule through the unicycle of
      ``reward.derivatives``, 3-4 times faster than "autograd", double backward through the
      rollout (the former way)
    - line_search: "strong_wolfe" (default) or "armijo" (L-BFGS only)
    - max_line_search: objective evaluations per line search
    - starts: names from ``STARTS``, optimised together; the best reward is kept
    - chunk_size: scenarios per optimiser call (0 = all at once), to bound memory
    """

    method: str = "lbfgs"
    max_iter: int = 500
    polish_iter: int = 50
    history: int = 10
    grad_tol: float = 1e-6
    grad_test: str = "weights"
    hessian: str = "assembly"
    preconditioner: str = "hessian"
    precondition_after: int = 50
    precondition_every: int = 25
    line_search: str = "strong_wolfe"
    max_line_search: int = 25
    starts: tuple[str, ...] = ("initial_speed",)
    chunk_size: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "starts", tuple(self.starts))
        if self.method not in METHODS:
            raise ConfigError(f"planner.method must be one of {METHODS}, got {self.method!r}")
        if self.grad_test not in GRAD_TESTS:
            raise ConfigError(
                f"planner.grad_test must be one of {GRAD_TESTS}, got {self.grad_test!r}"
            )
        if self.hessian not in HESSIANS:
            raise ConfigError(f"planner.hessian must be one of {HESSIANS}, got {self.hessian!r}")
        if self.preconditioner not in PRECONDITIONERS:
            raise ConfigError(
                f"planner.preconditioner must be one of {PRECONDITIONERS}, "
                f"got {self.preconditioner!r}"
            )
        if self.line_search not in LINE_SEARCHES:
            raise ConfigError(
                f"planner.line_search must be one of {LINE_SEARCHES}, got {self.line_search!r}"
            )
        unknown = [s for s in self.starts if s not in STARTS]
        if unknown or not self.starts or len(set(self.starts)) != len(self.starts):
            raise ConfigError(
                f"planner.starts must be distinct names from {sorted(STARTS)}, got {self.starts}"
            )
        least_values = (
            ("chunk_size", 0),
            ("max_iter", 1),
            ("polish_iter", 0),
            ("precondition_after", 0),
            ("precondition_every", 0),
        )
        for name, least in least_values:
            if getattr(self, name) < least:
                raise ConfigError(f"planner.{name} must be >= {least}, got {getattr(self, name)}")
        if not self.grad_tol > 0:
            raise ConfigError(f"planner.grad_tol must be > 0, got {self.grad_tol}")


@dataclass
class PlanResult:
    """Planned trajectories of N scenarios; every field is batched.

    - actions: (N, K, 2) u*_0..u*_{K-1}
    - states: (N, K+1, 3) x_0..x_K rolled out from the scenario's x_0 by ``actions``
    - reward: (N,) R(u*)
    - iterations, evaluations: (N,) int64 of the kept start
    - grad_norm: (N,) |dR/du|_inf at u*; relative_grad: grad_norm / max(1, |reward|)
    - scaled_grad: (N,) grad_norm / the scale of ``grad_test`` (relative_grad for "relative")
    - converged: (N,) bool, scaled_grad <= grad_tol
    - status: (N,) int64 ``unpred.planning.optimisers.Status`` codes
    - polished: (N,) bool, finished by Newton after L-BFGS (iterations count both)
    - start: (N,) int64 index into ``starts`` of the kept start
    """

    actions: Tensor
    states: Tensor
    reward: Tensor
    iterations: Tensor
    evaluations: Tensor
    grad_norm: Tensor
    relative_grad: Tensor
    scaled_grad: Tensor
    converged: Tensor
    status: Tensor
    polished: Tensor
    start: Tensor
    starts: tuple[str, ...] = field(default=())

    @classmethod
    def concat(cls, parts: list[PlanResult]) -> PlanResult:
        tensors = {
            name: torch.cat([getattr(p, name) for p in parts])
            for name in cls.__dataclass_fields__
            if name != "starts"
        }
        return cls(**tensors, starts=parts[0].starts)


def start_actions(scene: ScenarioBatch, name: str) -> Tensor:
    """Constant-speed, zero-turn-rate actions (N, K, 2) of start ``name``."""
    if name not in STARTS:
        raise ConfigError(f"unknown planner start {name!r}; known: {sorted(STARTS)}")
    speed = STARTS[name](scene).to(torch.float64)
    actions = torch.zeros(
        scene.num_scenarios, scene.horizon, 2, dtype=torch.float64, device=speed.device
    )
    actions[..., 0] = speed[:, None]
    return actions


class ScenarioObjective:
    """R(u) = ``reward.total`` of flattened actions, for any subset of a batch's scenarios.

    ``objective(u, rows)``: u (n, 2K) flattened actions (v_0, omega_0, v_1, ...), rows (n,)
    int64 -> (n,) rewards, where row r is scenario r mod N (so that stacked starts share one
    scene). The scene's per-step neighbour and lane data (``features.step_context``) are
    gathered and checked once here instead of at every evaluation; the value is that of
    ``reward.total`` (a test holds them equal). ``theta`` (N, p), if given, weights each
    scenario's features with its own row instead of ``reward.theta``.
    """

    def __init__(self, scene: ScenarioBatch, reward: LinearReward, theta: Tensor | None = None):
        self.scene = scene
        self.n, self.k = scene.num_scenarios, scene.horizon
        self.x0 = scene.ego_states[:, 0].to(torch.float64)
        self.context = step_context(scene, torch.float64)
        self.reward = reward
        self.index = feature_indices(reward.features)
        p = len(self.index)
        if theta is not None and tuple(theta.shape) != (self.n, p):
            raise ConfigError(
                f"per-scenario theta has shape {tuple(theta.shape)}, expected ({self.n}, {p})"
            )
        self.theta = (reward.theta if theta is None else theta).to(self.x0)

    def __call__(self, u: Tensor, rows: Tensor) -> Tensor:
        scenarios = rows % self.n
        context = StepContext(*(t[scenarios] for t in self.context))
        actions = u.view(-1, self.k, 2)
        states = rollout(self.x0[scenarios], actions)
        raw = features_at(states, actions, context, self.reward.config)
        summed = self.reward.normaliser.apply(raw)[..., self.index].sum(dim=1)
        if self.theta.dim() == 1:
            return summed @ self.theta
        # A row-wise product rounds differently from the matrix product above, so a plan near
        # a fork of the reward (pass a car or fall back) can end in the other local optimum
        # (benchmarks/bench_two_stage.py counts them).
        return (summed * self.theta[scenarios]).sum(dim=-1)

    def hessian(self, u: Tensor, rows: Tensor) -> Tensor:
        """(n, 2K, 2K) Hessian of R at u (n, 2K) of ``rows`` (n,), by the exact chain-rule
        assembly of :func:`unpred.reward.derivatives.feature_derivatives` (a test holds it equal
        to autograd's), HESSIAN_BLOCK rows at a time to bound the (n, p, 2K, 2K) per feature."""
        parts = []
        for i in range(0, len(rows), HESSIAN_BLOCK):
            sub = rows[i : i + HESSIAN_BLOCK]
            scenarios = sub % self.n
            _, per_feature = feature_derivatives(
                self.scene.select(scenarios),
                u[i : i + HESSIAN_BLOCK].detach().view(-1, self.k, 2),
                self.reward.config,
                self.reward.normaliser,
                self.reward.features,
            )
            if self.theta.dim() == 1:
                parts.append(torch.einsum("p,npij->nij", self.theta, per_feature))
            else:
                parts.append(torch.einsum("np,npij->nij", self.theta[scenarios], per_feature))
        return torch.cat(parts)

    def weight_scale(self, rows: Tensor) -> Tensor:
        """(n,) sum_j |theta_j| of the rows' scenarios (1 where theta is 0), rows (n,) int64.

        Each normalised feature spans [0, 1] over the training steps, so this is how much one
        step's reward varies there: the scale of the "weights" gradient test.
        """
        theta = self.theta if self.theta.dim() == 1 else self.theta[rows % self.n]
        scale = theta.abs().sum(dim=-1).expand(rows.shape)
        return torch.where(scale > 0, scale, torch.ones_like(scale))

    def grad_scale(self, rows: Tensor, grad_test: str) -> Tensor | None:
        """The optimisers' ``grad_scale`` (n,) of ``grad_test`` for ``rows``; None = relative."""
        return self.weight_scale(rows) if grad_test == "weights" else None


def _optimise(
    scene: ScenarioBatch,
    reward: LinearReward,
    config: PlannerConfig,
    theta: Tensor | None,
    init: Tensor | None,
    metric: Hessian | None = None,
) -> PlanResult:
    """Plan one chunk: all starts stacked into one batch of len(starts) * N rows, or the
    given initial actions ``init`` (N, K, 2) as the only start (``metric``: see ``plan``)."""
    n, k = scene.num_scenarios, scene.horizon
    starts = config.starts if init is None else (INIT_START,)
    if init is None:
        u0 = torch.cat([start_actions(scene, s) for s in starts]).reshape(-1, 2 * k)
    else:
        u0 = init.reshape(n, 2 * k)
    objective = ScenarioObjective(scene, reward, theta)
    rows = torch.arange(len(u0), device=u0.device)
    grad_scale = objective.grad_scale(rows, config.grad_test)
    if config.method == "lbfgs":
        hessian = metric
        if metric is None and config.preconditioner == "hessian":
            hessian = _hessian(objective, config, rows)
        out = lbfgs_maximise(
            objective,
            u0,
            hessian,
            max_iter=config.max_iter,
            history=config.history,
            grad_tol=config.grad_tol,
            line_search=config.line_search,
            max_line_search=config.max_line_search,
            row_indexed=True,
            grad_scale=grad_scale,
            precondition_after=config.precondition_after,
            precondition_every=config.precondition_every,
            factored=metric is not None,
        )
        polished = _polish(objective, out, config, grad_scale)
    else:
        out = newton_maximise(
            objective,
            u0,
            _hessian(objective, config, rows),
            max_iter=config.max_iter,
            grad_tol=config.grad_tol,
            max_line_search=config.max_line_search,
            row_indexed=True,
            grad_scale=grad_scale,
        )
        polished = torch.zeros_like(out.converged)
    best = _best_start(out, n, len(starts))
    pick = best * n + torch.arange(n, device=best.device)
    actions = out.x[pick].view(n, k, 2)
    x0 = scene.ego_states[:, 0].to(actions)
    states = torch.cat([x0[:, None], rollout(x0, actions)], dim=1)
    return PlanResult(
        actions=actions,
        states=states,
        reward=out.value[pick],
        iterations=out.iterations[pick],
        evaluations=out.evaluations[pick],
        grad_norm=out.grad_norm[pick],
        relative_grad=out.relative_grad[pick],
        scaled_grad=out.scaled_grad[pick],
        converged=out.converged[pick],
        status=out.status[pick],
        polished=polished[pick],
        start=best,
        starts=starts,
    )


def _polish(
    objective: ScenarioObjective,
    out: OptimResult,
    config: PlannerConfig,
    grad_scale: Tensor | None,
) -> Tensor:
    """Finish the unconverged finite rows of ``out`` by damped Newton, in place; (rows,) mask."""
    todo = ~out.converged & (out.status != Status.NON_FINITE)
    if config.polish_iter == 0 or not todo.any():
        return torch.zeros_like(todo)
    rows = torch.nonzero(todo).flatten()
    log.info("polishing %d plans with damped Newton", rows.numel())
    newton = newton_maximise(
        lambda u, sub: objective(u, rows[sub]),
        out.x[rows],
        _hessian(objective, config, rows),
        max_iter=config.polish_iter,
        grad_tol=config.grad_tol,
        max_line_search=config.max_line_search,
        row_indexed=True,
        grad_scale=None if grad_scale is None else grad_scale[rows],
    )
    # Newton's line search only accepts increases, so the polished point is never worse
    for name in ("x", "value", "grad_norm", "relative_grad", "scaled_grad", "converged", "status"):
        getattr(out, name)[rows] = getattr(newton, name)
    out.iterations[rows] += newton.iterations
    out.evaluations[rows] += newton.evaluations
    return todo


def _hessian(objective: ScenarioObjective, config: PlannerConfig, rows: Tensor) -> Hessian:
    """Newton's Hessian callback on the objective's ``rows`` (its ``sub`` index into them)."""
    if config.hessian == "assembly":
        return lambda u, sub: objective.hessian(u, rows[sub])
    return autograd_hessian(lambda u, sub: objective(u, rows[sub]), row_indexed=True)


def _offset(metric: Hessian, first: int) -> Hessian:
    """``metric`` of a chunk starting at scenario ``first`` (its rows are the chunk's)."""
    return lambda u, rows: metric(u, rows + first)


def _best_start(out: OptimResult, n: int, n_starts: int) -> Tensor:
    """(N,) index of the start with the best reward, converged starts preferred."""
    value = out.value.view(n_starts, n)
    converged = out.converged.view(n_starts, n)
    any_converged = converged.any(dim=0, keepdim=True)
    eligible = converged | ~any_converged
    masked = torch.where(eligible, value, torch.full_like(value, -torch.inf))
    return masked.argmax(dim=0)


def plan(
    scene: ScenarioBatch,
    reward: LinearReward,
    config: PlannerConfig,
    theta: Tensor | None = None,
    init: Tensor | None = None,
    metric: Hessian | None = None,
) -> PlanResult:
    """Maximise ``reward.total`` over the actions of every scenario of ``scene``.

    ``theta`` (N, p), optional: one weight vector per scenario in place of ``reward.theta``
    (the reward's features and normaliser are kept), so that many rewards plan in one batch.
    ``init`` (N, K, 2), optional: initial actions, the only start in place of
    ``config.starts`` (``PlanResult.starts`` is then ("init",)), to warm-start from earlier
    plans, e.g. those under nearby weights; a plan that already passes the gradient test takes
    0 iterations. ``metric`` (``metric(u (n, D), rows (n,)) -> (n, D, D)``, with ``init``
    and method lbfgs only): the lower Cholesky factors L of the preconditioner of the
    scenarios ``rows`` (L L^T = -H + lam I, the damped negative Hessian) in place of those of
    the exact Hessian at the current point, e.g. factors computed once at the plans ``init``
    came from (:mod:`unpred.planning.continuation`); the Newton polish keeps the exact Hessian.
    Runs on the device of the scene's tensors, in float64. Returns a
    :class:`PlanResult` with N = ``len(scene)`` rows, in the scene's order.
    """
    scene = scene.to(dtype=torch.float64)
    n = scene.num_scenarios
    if init is not None:
        expected = (n, scene.horizon, 2)
        if tuple(init.shape) != expected:
            raise ConfigError(f"init has shape {tuple(init.shape)}, expected {expected}")
        init = init.detach().to(device=scene.ego_states.device, dtype=torch.float64)
    if metric is not None and (init is None or config.method != "lbfgs"):
        raise ConfigError("a planner metric needs init and planner.method lbfgs")
    size = config.chunk_size or max(n, 1)
    parts = [
        _optimise(
            scene.select(slice(i, i + size)),
            reward,
            config,
            None if theta is None else theta[i : i + size],
            None if init is None else init[i : i + size],
            None if metric is None else _offset(metric, i),
        )
        for i in range(0, max(n, 1), size)
    ]
    result = PlanResult.concat(parts) if len(parts) > 1 else parts[0]
    n_ok = int(result.converged.sum())
    log.info(
        "planned %d scenarios (%s, starts %s): %d converged, median %d iterations",
        n,
        config.method,
        ",".join(result.starts),
        n_ok,
        int(result.iterations.median()) if n else 0,
    )
    if n_ok < n:
        log.warning(
            "%d of %d plans did not pass the %s gradient test at %.1e",
            n - n_ok,
            n,
            config.grad_test,
            config.grad_tol,
        )
    return result
