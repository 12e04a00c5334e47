"""Which likelihood a reward is fitted by (``irl.method``), and the fit itself.

- ``demonstration`` (default, the paper's): the Laplace expansion around each demonstration
  (:func:`unpred.irl.fit_irl`, docs/method/irl.md).
- ``optimum``: the Laplace model centred at the planner's optimum (:func:`unpred.irl.optimum.
  fit_optimum`, docs/method/optimum.md), a normalised density that is exact on the
  well-specified world. It starts from the paper's estimate, fitted first on the same
  demonstrations, and reports that start beside its own result (``start_fit``).

The ``irl`` config section is :class:`EstimatorConfig`: every key of
:class:`~unpred.irl.result.IRLConfig` (the paper's fit, used by both methods) plus ``method``
and ``optimum`` (the keys of :class:`~unpred.irl.optimum.OptimumConfig`).
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from typing import Any

import torch
from torch import Tensor

from unpred.data.scenarios import ScenarioBatch
from unpred.irl.optimum import OptimumConfig, OptimumResult, fit_optimum
from unpred.irl.result import IRLConfig, IRLResult
from unpred.irl.solver import fit_irl
from unpred.irl.warm_start import check_warm_start, nested_start
from unpred.planning.planner import PlannerConfig
from unpred.reward.features import FeatureConfig, FeatureNormaliser
from unpred.utils.errors import ConfigError

log = logging.getLogger(__name__)

DEMONSTRATION, OPTIMUM = "demonstration", "optimum"
METHODS = (DEMONSTRATION, OPTIMUM)
NOT_A_START = ("unbounded_in_scale", "no_demonstrations")
"""Statuses of the paper's fit that leave no theta to start the optimum fit from."""


@dataclass
class EstimatorConfig(IRLConfig):
    """The ``irl`` section: the paper's fit (:class:`IRLConfig`'s keys), the method, and the
    settings of the fit at the optimum.

    - method: "demonstration" (the paper's likelihood) or "optimum" (the Laplace model at the
      planner's optimum, started from the paper's estimate)
    - optimum: :class:`OptimumConfig` (``irl.optimum.*``), read with method "optimum"
    - warm_start: "nested" (a model starts from the fitted weights of the largest model
      nested in it, :mod:`unpred.irl.warm_start`) or "none" (from ``theta_init``); the
      likelihood's maximiser is unique, so this changes the iterations, not the result
    """

    method: str = DEMONSTRATION
    optimum: OptimumConfig = field(default_factory=OptimumConfig)
    warm_start: str = "nested"

    def __post_init__(self) -> None:
        super().__post_init__()
        check_method(self.method, "irl.method")
        check_warm_start(self.warm_start)

    def paper(self) -> IRLConfig:
        """The settings of the paper's fit alone."""
        return IRLConfig(**{f.name: getattr(self, f.name) for f in fields(IRLConfig)})


def check_method(method: str, where: str) -> str:
    if method not in METHODS:
        raise ConfigError(f"{where}={method!r}; expected one of {METHODS}")
    return method


def fingerprint_settings(config: EstimatorConfig, method: str) -> dict[str, Any]:
    """What a fit by ``method`` depends on: the paper's settings, and the optimum's when it
    is used (so a demonstration fit's cache survives a change of ``irl.optimum``)."""
    out: dict[str, Any] = {"irl": config.paper().__dict__.copy(), "method": method}
    if method == OPTIMUM:
        # keep_derivatives changes the memory held, not the fit (tested).
        out["optimum"] = {
            k: v for k, v in config.optimum.__dict__.items() if k != "keep_derivatives"
        }
    return out


def fit_reward(
    G: Tensor,
    Hs: Tensor,
    scenes: ScenarioBatch,
    features: Sequence[str],
    feature_config: FeatureConfig,
    normaliser: FeatureNormaliser,
    config: EstimatorConfig,
    method: str,
    planner: PlannerConfig,
    callback: Callable[[str, dict[str, Any]], None] | None = None,
    fitted: Mapping[str, tuple[Sequence[str], Mapping[str, Any]]] | None = None,
) -> IRLResult:
    """theta >= 0 of one reward by ``method``.

    Args:
        G (N, p, D), Hs (N, p, D, D): the features' derivatives at the demonstrations
            (the paper's likelihood; also the optimum fit's start).
        scenes: the N scenarios; their ego actions are the demonstrations.
        features: the p feature names; feature_config, normaliser: as the reward's.
        config: the ``irl`` section; method: "demonstration" or "optimum".
        planner: the planner's settings (the optimum fit plans with them).
        callback: called as callback(method, history entry) at every solver iteration.
        fitted: name -> (features, result dict) of the models fitted so far on the same
            demonstrations; with ``irl.warm_start = nested`` the paper's fit starts from the
            largest one nested in this model (:func:`unpred.irl.warm_start.nested_start`)
            instead of ``irl.theta_init``.

    Returns:
        The paper's IRLResult, or an OptimumResult whose ``start_fit`` summarises the paper's
        fit it started from. When the paper's fit leaves no start, its result is returned.
    """
    check_method(method, "irl.method")

    def relay(name: str) -> Callable[[dict[str, Any]], None] | None:
        if callback is None:
            return None
        return lambda entry: callback(name, entry)

    paper_config = config.paper()
    start = None
    if config.warm_start == "nested" and fitted:
        start = nested_start(features, fitted)
    if start is not None:
        paper_config = replace(paper_config, theta_init=start[1])
    paper = fit_irl(G, Hs, paper_config, features, relay(DEMONSTRATION))
    if start is not None:
        paper.started_from = start[0]
    if method == DEMONSTRATION or paper.status in NOT_A_START:
        return paper
    theta0 = torch.as_tensor(paper.theta, dtype=torch.float64).clamp_min(0.0)
    if not bool(torch.isfinite(theta0).all()) or float(theta0.sum()) <= 0:
        theta0 = torch.ones(len(features), dtype=torch.float64)
    result = fit_optimum(
        scenes, features, feature_config, normaliser, theta0, config.optimum, planner,
        relay(OPTIMUM),
    )  # fmt: skip
    result.start_fit = {
        "method": DEMONSTRATION,
        "status": paper.status,
        "message": paper.message,
        "theta": paper.theta,
        "log_likelihood": paper.log_likelihood,
        "n_used": paper.n_used,
        "standard_errors": paper.standard_errors,
    }
    log.info(
        "optimum fit: %s; theta %s (the paper's start: %s)", result.message, result.theta,
        paper.theta,
    )  # fmt: skip
    return result


def result_from_dict(data: dict[str, Any]) -> IRLResult:
    """An IRLResult or OptimumResult back from its ``to_dict()``, by its ``method``."""
    if data.get("method") == OPTIMUM:
        return OptimumResult(**data)
    return IRLResult(**data)
