"""Settings and result of the fit at the planner's optimum (docs/method/optimum.md)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from unpred.irl.result import IRLResult
from unpred.utils.errors import ConfigError

EXTRA_STARTS = ("uniform", "none")
INITIAL_PLANS = ("best", "planner", "demonstration")
CURVATURES = ("fisher_secant", "fisher", "bhhh_secant", "bhhh")


@dataclass  # not frozen: a node of the irl config section, which Hydra merges into
class OptimumConfig:
    """Settings of :func:`unpred.irl.optimum.fit_optimum` (keys ``irl.optimum.*``).

    - max_iter: outer (scoring) iterations per start
    - curvature: the outer step's curvature. "fisher_secant" (default): the Fisher
      information plus a secant correction learnt from the steps (NL2SOL's structured
      update), which converges in fewer outer iterations where the observed curvature differs
      from the Fisher information; "fisher": plain Fisher scoring; "bhhh_secant" and "bhhh":
      the same with the outer product of the per-scenario scores (BHHH) in place of the
      Fisher information. Its expectation under the model is the Fisher information, and it
      needs the scores only, whose third derivatives are one reverse pass instead of p
      forward ones; the exact Fisher information is then computed once, at the estimate, for
      the standard errors
    - step_tol: converged when every free weight's Fisher-scoring (or BHHH) step (without the
      secant correction) is below this many of its standard errors (weights at 0 with a negative
      gradient are not free)
    - max_halvings: step halvings before a start gives up (the likelihood did not rise)
    - step_growth: each line search after the first starts at min(1, step_growth times the
      step length accepted by the previous one), instead of the full step (None: always the
      full step); every trial re-plans all N scenarios
    - sufficient_increase: Armijo constant of the step acceptance
    - plan_grad_tol: relative gradient |dR/du|_inf / max(1, |R|) every plan is polished to by
      Newton (the planner's own default is 1e-6)
    - newton_iter: Newton iterations of that polish
    - switch_distance: metres; a plan whose positions move farther between two outer iterates
      counts as having switched local optimum
    - switch_halvings: halvings during which a step that switches a plan is refused (the
      likelihood jumps there, off the smooth piece the scores describe); later ones accept it
    - initial_plans: the plans each start begins from, then continued in theta: "best" (per
      scenario the better by L_n of the planner's own plan and the local optimum the
      planner's L-BFGS reaches from the demonstration), "planner" (the planner's own starts
      only: the literal planner's optimum), "demonstration" (from the demonstrations only)
    - branch_rounds: with initial_plans "best", how many times a start, once stopped, swaps
      in the plans nearer the demonstrations that raise L_n and goes on (0: never)
    - extra_start: "uniform" (all weights 1, at their best scale) beside the given start, or
      "none"; the start with the higher likelihood is kept and both are reported
    - block_size: scenarios per pass of the derivatives at the optimum (G, H, the third
      derivatives and the Fisher information: memory about 4 * block_size * p * (2K)^2 * 8
      bytes); larger blocks amortise the per-call cost of the forward-mode passes
    - cold_check: at the end of each start, plan cold at its theta (the planner's own starts)
      and count the continued plans that differ (a diagnostic; one more plan per start)
    - chunk_size: scenarios per chunk of the Hessian assemblies inside a block (temporaries
      about 40 * chunk_size * p * (2K)^2 * 8 bytes)
    - keep_derivatives: keep the features' G and H at the plans of each evaluated theta, so
      that the scores at the accepted step do not compute them again (N p (2K)^2 8 bytes per
      kept point: about 1.1 GB at N = 1000, K = 70, p = 7; false computes them twice)
    """

    max_iter: int = 30
    curvature: str = "fisher_secant"
    step_tol: float = 1e-3
    max_halvings: int = 12
    step_growth: float | None = 2.0
    sufficient_increase: float = 1e-4
    plan_grad_tol: float = 1e-10
    newton_iter: int = 30
    switch_distance: float = 1.0
    switch_halvings: int = 4
    initial_plans: str = "best"
    branch_rounds: int = 2
    extra_start: str = "uniform"
    cold_check: bool = True
    block_size: int = 128
    chunk_size: int = 8
    keep_derivatives: bool = True

    def __post_init__(self) -> None:
        for name, least in (
            ("max_iter", 1),
            ("max_halvings", 0),
            ("newton_iter", 1),
            ("switch_halvings", 0),
            ("branch_rounds", 0),
        ):
            if getattr(self, name) < least:
                raise ConfigError(
                    f"irl.optimum.{name} must be >= {least}, got {getattr(self, name)}"
                )
        for name in ("block_size", "chunk_size"):
            if getattr(self, name) < 1:
                raise ConfigError(f"irl.optimum.{name} must be >= 1, got {getattr(self, name)}")
        if self.step_growth is not None and not self.step_growth >= 1.0:
            raise ConfigError(
                f"irl.optimum.step_growth must be >= 1 or null, got {self.step_growth}"
            )
        for name in ("step_tol", "plan_grad_tol", "switch_distance"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"irl.optimum.{name} must be > 0, got {getattr(self, name)}")
        if not 0 <= self.sufficient_increase < 0.5:
            raise ConfigError(
                f"irl.optimum.sufficient_increase must be in [0, 0.5), got "
                f"{self.sufficient_increase}"
            )
        if self.curvature not in CURVATURES:
            raise ConfigError(
                f"irl.optimum.curvature must be one of {CURVATURES}, got {self.curvature!r}"
            )
        if self.initial_plans not in INITIAL_PLANS:
            raise ConfigError(
                f"irl.optimum.initial_plans must be one of {INITIAL_PLANS}, got "
                f"{self.initial_plans!r}"
            )
        if self.extra_start not in EXTRA_STARTS:
            raise ConfigError(
                f"irl.optimum.extra_start must be one of {EXTRA_STARTS}, got {self.extra_start!r}"
            )


@dataclass
class OptimumResult(IRLResult):
    """:class:`unpred.irl.result.IRLResult` of the fit at the planner's optimum.

    The inherited fields keep their meaning, read for this likelihood: ``standard_errors``
    and ``covariance`` come from the Fisher information; ``n_not_negative_definite`` counts
    the scenarios whose plan is a saddle at the returned theta; ``newton_step_rms`` is
    sqrt(mean_n |u_n - u*|^2 / D), the typical distance of a demonstration from its plan;
    ``regularisation`` is "none" and ``theta_r`` 0; ``iterations`` counts the kept start's
    Fisher-scoring iterations. ``history`` has one entry per outer iteration of every start:
    {"iteration", "start", "theta", "log_likelihood", "n_used", "n_saddle",
    "n_not_converged", "step_se"} and, once the step is taken, "step_length", "trials" (plans
    of the line search) and "n_switched"; "round" counts the branch rounds, and the last entry
    of a round has "branches_swapped".

    Added: method ("optimum"); n_saddle / n_not_converged: scenarios left out at the returned
    theta because their plan is not a strict maximum (A not positive definite) / did not
    reach ``plan_grad_tol``; n_switched: plans that switched local optimum over the kept
    start's iterations (counted per iteration, summed); n_cold_differs: of the used plans at
    the returned theta, those more than ``switch_distance`` from the planner's cold plans
    there (``cold_check``), and log_likelihood_cold the likelihood with those cold plans
    (NaN without the check); step_se: the last Fisher-scoring step in standard errors;
    score: (p,) sum_n dL_n/dtheta at theta; fisher: (p, p) summed Fisher information;
    starts: one summary per start ({"start", "theta_start", "theta", "log_likelihood",
    "n_used", "n_saddle", "n_not_converged", "iterations", "status", "message",
    "n_switched", "log_likelihood_cold", "n_cold_differs", "kept"}); scores: (n_used, p)
    the per-scenario dL_n/dtheta at theta (the linearised bootstrap's input); start_fit: the
    paper's fit the pipeline started from (``unpred.irl.estimator.fit_reward``); timing: seconds of
    "planning", "derivatives" (G, H and the third derivatives at the plans), "likelihood"
    (value, gradient, Fisher) and "total".
    """

    method: str = "optimum"
    n_saddle: int = 0
    n_not_converged: int = 0
    n_switched: int = 0
    n_cold_differs: int = 0
    log_likelihood_cold: float = float("nan")
    step_se: float = float("nan")
    score: list[float] = field(default_factory=list)
    fisher: list[list[float]] = field(default_factory=list)
    starts: list[dict[str, Any]] = field(default_factory=list)
    timing: dict[str, float] = field(default_factory=dict)
    scores: list[list[float]] = field(default_factory=list)
    start_fit: dict[str, Any] = field(default_factory=dict)
