"""The linear lane-change reward R(u) = sum_k theta^T phi_norm(x_{k+1}, u_k)
(docs/method/features.md).

Notation: N scenarios, K steps, p selected features (5 for the baseline, 7 for the
unpredictability-aware reward). The states are rolled out from each scenario's x_0 with the
unicycle, so R is a differentiable (autograd, float64) function of the actions alone, as the
planner needs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from unpred.data.scenarios import ScenarioBatch
from unpred.reward.dynamics import rollout
from unpred.reward.features import (
    FeatureConfig,
    FeatureNormaliser,
    compute_features,
    feature_indices,
)
from unpred.utils.errors import ConfigError
from unpred.utils.options import build


def summed_features(
    actions: torch.Tensor,
    scene: ScenarioBatch,
    config: FeatureConfig,
    normaliser: FeatureNormaliser,
    features: tuple[str, ...],
) -> torch.Tensor:
    """Sum over the K steps of the normalised selected features: actions (N, K, 2) -> (N, p)."""
    states = rollout(scene.ego_states[:, 0].to(actions), actions)
    raw = compute_features(states, actions, scene, config)
    return normaliser.apply(raw)[..., feature_indices(features)].sum(dim=1)


@dataclass
class LinearReward:
    """theta (p,) >= 0 weighting the normalised ``features`` (names from FEATURE_NAMES)."""

    theta: torch.Tensor
    features: tuple[str, ...]
    config: FeatureConfig
    normaliser: FeatureNormaliser

    def __post_init__(self) -> None:
        self.features = tuple(self.features)
        feature_indices(self.features)
        if self.theta.shape != (len(self.features),):
            raise ConfigError(
                f"theta has shape {tuple(self.theta.shape)}, expected ({len(self.features)},) "
                f"for features {self.features}"
            )

    def per_feature(self, actions: torch.Tensor, scene: ScenarioBatch) -> torch.Tensor:
        """(N, p) sum over steps of each normalised selected feature for actions (N, K, 2)."""
        return summed_features(actions, scene, self.config, self.normaliser, self.features)

    def total(self, actions: torch.Tensor, scene: ScenarioBatch) -> torch.Tensor:
        """(N,) reward theta^T per_feature of actions (N, K, 2)."""
        return self.per_feature(actions, scene) @ self.theta.to(actions)

    def to_dict(self) -> dict[str, Any]:
        return {
            "theta": self.theta.tolist(),
            "features": list(self.features),
            "config": self.config.to_dict(),
            "normaliser": self.normaliser.to_dict(),
        }

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> LinearReward:
        missing = {"theta", "features", "config", "normaliser"} - set(values)
        if missing:
            raise ConfigError(f"stored reward lacks {sorted(missing)}")
        return cls(
            theta=torch.tensor(values["theta"], dtype=torch.float64),
            features=tuple(values["features"]),
            config=build(FeatureConfig, values["config"], "stored reward config"),
            normaliser=FeatureNormaliser.from_dict(values["normaliser"]),
        )
