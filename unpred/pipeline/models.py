"""The reward models a run learns and compares (``reward.models`` of the config).

Each model names its features and the source of the z its unpredictability features read
(:mod:`unpred.unpredictability.sources`)::

    models:
      baseline: {features: [phi_d, phi_v, phi_a, phi_p, phi_f]}
      unpredictability: {features: [..., phi_pz, phi_fz], z: observed}
      placebo_shuffled: {features: [..., phi_pz, phi_fz], z: shuffled}

A bare list of features is a model with ``z: observed``; a null entry leaves the model out.
``baseline`` and ``unpredictability`` are the paper's theta_w and theta_w+ and must be
present; every other model is a control compared against both.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from unpred.reward.features import feature_indices
from unpred.unpredictability.sources import OBSERVED, check_source
from unpred.utils.errors import ConfigError

BASELINE, AWARE = "baseline", "unpredictability"
"""The two models of the paper's comparison: MEE_w and MEE_w+."""

Z_FEATURES = ("phi_pz", "phi_fz")


@dataclass(frozen=True)
class ModelSpec:
    """One reward model: its name, features and z source."""

    name: str
    features: tuple[str, ...]
    z: str = OBSERVED

    @property
    def reads_z(self) -> bool:
        return any(f in Z_FEATURES for f in self.features)

    @property
    def scenes_source(self) -> str:
        """The z source whose scenarios it is fitted and planned on (observed without z)."""
        return self.z if self.reads_z else OBSERVED


def model_specs(cfg: Mapping[str, Any]) -> dict[str, ModelSpec]:
    """Name -> ModelSpec of ``cfg['reward']['models']``, in config order, checked."""
    models = cfg["reward"]["models"]
    if not isinstance(models, Mapping):
        raise ConfigError("reward.models must map model names to their features")
    specs = {}
    for name, value in models.items():
        where = f"reward.models.{name}"
        if value is None:
            continue  # `reward.models.<name>: null` leaves a model of the defaults out
        if isinstance(value, Mapping):
            unknown = set(value) - {"features", "z"}
            if unknown or "features" not in value:
                raise ConfigError(f"{where}: expected keys features and z, got {sorted(value)}")
            features, source = value["features"], value.get("z", OBSERVED)
        else:
            features, source = value, OBSERVED
        features = tuple(str(f) for f in features)
        feature_indices(features)  # unknown names fail here, before any work
        specs[str(name)] = ModelSpec(str(name), features, check_source(str(source), f"{where}.z"))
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
