"""The reward models a run learns and compares (``reward`` of the config, :class:`RewardConfig`).

Each model names its features and the source of the z its unpredictability features read
(:mod:`unpred.unpredictability.sources`)::

    models:
      baseline: {features: [phi_d, phi_v, phi_a, phi_p, phi_f]}
      unpredictability: {features: [..., phi_pz, phi_fz], z: observed}
      placebo_shuffled: {features: [..., phi_pz, phi_fz], z: shuffled}

A null entry leaves the model out. ``baseline`` and ``unpredictability`` are the paper's
theta_w and theta_w+ and must be present; every other model is a control compared against both.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from unpred.irl.estimator import DEMONSTRATION, check_method
from unpred.reward.features import feature_indices
from unpred.unpredictability.sources import OBSERVED, check_source
from unpred.utils.errors import ConfigError
from unpred.utils.options import build

BASELINE, AWARE = "baseline", "unpredictability"
"""The two models of the paper's comparison: MEE_w and MEE_w+."""

Z_FEATURES = ("phi_pz", "phi_fz")


@dataclass
class RewardModel:
    """One entry of ``reward.models``: the features (names of
    :data:`unpred.reward.features.FEATURE_NAMES`), the z source their phi_pz / phi_fz read,
    and the likelihood it is fitted by (``estimator``: demonstration | optimum; null: the
    run's ``irl.method``)."""

    features: list[str]
    z: str = OBSERVED
    estimator: str | None = None


@dataclass
class RewardConfig:
    """The rewards learned and compared (``reward``; conf/reward/).

    - models: name -> :class:`RewardModel`, or null to leave a model of the defaults out
    - label_z_m: the z (m) the ``labels`` source gives a neighbour the synthetic generator made
      erratic (0 for the others). The z features see it as c_p z^2: 0.0516 m gives 800 m^2 at
      the default c_p = 3e5, the shrink the IDM drivers' caution is sized by (and that 0.2 m
      gave at the former default 2e4; ``method=paper`` keeps that pair). Scale it with c_p:
      z = sqrt(800 m^2 / c_p).
    """

    models: dict[str, RewardModel | None] = field(default_factory=dict)
    label_z_m: float = 0.0516


@dataclass(frozen=True)
class ModelSpec:
    """One reward model: its name, features, z source and estimator (irl.method)."""

    name: str
    features: tuple[str, ...]
    z: str = OBSERVED
    estimator: str = DEMONSTRATION

    @property
    def reads_z(self) -> bool:
        return any(f in Z_FEATURES for f in self.features)

    @property
    def scenes_source(self) -> str:
        """The z source whose scenarios it is fitted and planned on (observed without z)."""
        return self.z if self.reads_z else OBSERVED


def model_specs(cfg: Mapping[str, Any]) -> dict[str, ModelSpec]:
    """Name -> ModelSpec of ``cfg['reward']['models']``, in config order, checked."""
    reward = build(RewardConfig, cfg["reward"], "reward")
    run_method = str((cfg.get("irl") or {}).get("method", DEMONSTRATION))
    check_method(run_method, "irl.method")
    specs = {}
    for name, model in reward.models.items():
        if model is None:
            continue  # `reward.models.<name>: null` leaves a model of the defaults out
        where = f"reward.models.{name}"
        features = tuple(str(f) for f in model.features)
        feature_indices(features)  # unknown names fail here, before any work
        estimator = run_method if model.estimator is None else model.estimator
        specs[str(name)] = ModelSpec(
            str(name),
            features,
            check_source(model.z, f"{where}.z"),
            check_method(estimator, f"{where}.estimator"),
        )
    for needed in (BASELINE, AWARE):
        if needed not in specs:
            raise ConfigError(f"reward.models must define {needed!r} (has {sorted(specs)})")
    return specs


def scenes_sources(specs: Mapping[str, ModelSpec]) -> list[str]:
    """The z sources whose scenarios the models are fitted and planned on, without repeats."""
    return list(dict.fromkeys(spec.scenes_source for spec in specs.values()))


def controls(specs: Mapping[str, ModelSpec]) -> list[str]:
    """The models beyond the paper's two, in config order."""
    return [name for name in specs if name not in (BASELINE, AWARE)]
