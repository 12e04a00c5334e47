"""Small hand-built ScenarioBatch objects for the dynamics, feature and derivative tests.

``lane_change_batch`` makes plausible left lane changes: the ego starts at (0, 0) heading
along +y (psi = pi/2) at ~20 m/s and moves one lane (3.7 m) toward -x; the four neighbours
drive straight at their own speeds in the original lane (x = 0) and the target lane
(x = -3.7), with an unpredictability z in the usual 0.05-2 m range.
"""

from __future__ import annotations

import math

import torch

from unpred.data.scenarios import ScenarioBatch
from unpred.data.tracks import DT
from unpred.reward.dynamics import rollout
from unpred.reward.features import FEATURE_NAMES, FeatureConfig, FeatureNormaliser, compute_features
from unpred.reward.linear import LinearReward

LANE = 3.7
M = 4


def scene_from_parts(
    x0: torch.Tensor,
    actions: torch.Tensor,
    neighbour_pos: torch.Tensor,
    neighbour_speed: torch.Tensor,
    neighbour_mask: torch.Tensor,
    z: torch.Tensor,
    target_line: torch.Tensor,
    lane_width: torch.Tensor,
    desired_speed: torch.Tensor,
) -> ScenarioBatch:
    """A batch from its physically meaningful parts; ids and frames get placeholder values.

    Shapes: x0 (N, 3), actions (N, K, 2), neighbour_pos (N, M, K+1, 2), neighbour_speed,
    neighbour_mask and z (N, M, K+1), target_line (N, 2), lane_width and desired_speed (N,).
    """
    n, k, _ = actions.shape
    f64 = dict(dtype=torch.float64)
    states = torch.cat([x0[:, None], rollout(x0, actions)], dim=1)
    return ScenarioBatch(
        ego_states=states,
        ego_actions=actions,
        neighbour_pos=neighbour_pos.to(**f64),
        neighbour_speed=neighbour_speed.to(**f64),
        neighbour_mask=neighbour_mask.bool(),
        neighbour_ids=torch.arange(n * M, dtype=torch.int64).reshape(n, M),
        target_line=target_line.to(**f64),
        origin_line=torch.zeros(n, 2, **f64),
        lane_width=lane_width.to(**f64),
        desired_speed=desired_speed.to(**f64),
        ego_ids=torch.arange(n, dtype=torch.int64),
        start_frame=torch.zeros(n, dtype=torch.int64),
        lc_frame=torch.full((n,), 20, dtype=torch.int64),
        direction=torch.full((n,), -1, dtype=torch.int64),
        offset=torch.zeros(n, 2, **f64),
        z=z.to(**f64),
        dataset=["hand"] * n,
        period=["t0"] * n,
        split="train",
    )


def lane_change_actions(n: int, k: int, gen: torch.Generator, speed: float = 20.0) -> torch.Tensor:
    """(n, K, 2) a left lane change: a turn-rate doublet moving ~one lane toward -x, noisy.

    The speed noise is a random walk of 0.05 m/s steps scaled by speed / 20.
    """
    t = torch.arange(k, dtype=torch.float64) * DT
    duration = k * DT
    # omega = A sin(2 pi t / T) moves the car sideways by about v A T^2 / (2 pi); pick A for
    # one lane width over the window.
    amp = 2 * math.pi * LANE / (speed * duration**2)
    omega = amp * torch.sin(2 * math.pi * t / duration)
    v = speed * (1 + 0.0025 * torch.randn(n, k, generator=gen, dtype=torch.float64).cumsum(1))
    omega = omega + 0.01 * torch.randn(n, k, generator=gen, dtype=torch.float64)
    return torch.stack([v, omega.expand(n, k)], dim=-1)


def lane_change_batch(
    n: int = 3,
    k: int = 12,
    seed: int = 0,
    *,
    gaps: tuple[float, float, float, float] = (25.0, -20.0, 12.0, -15.0),
    lateral: tuple[float, float, float, float] = (0.0, 0.0, -LANE, -LANE),
    speeds: tuple[float, float, float, float] = (19.0, 21.0, 20.5, 22.0),
    mask: torch.Tensor | None = None,
    target_line: tuple[float, float] = (-LANE, 0.01),
    ego_speed: float = 20.0,
    z_range: tuple[float, float] = (0.05, 1.55),
) -> ScenarioBatch:
    """N left lane changes of K steps with neighbours at longitudinal ``gaps`` from the ego.

    Neighbour slot order (origin preceding, origin following, target preceding, target
    following); ``mask`` (N, M, K+1) overrides the all-present default.
    """
    gen = torch.Generator().manual_seed(seed)
    actions = lane_change_actions(n, k, gen, ego_speed)
    x0 = torch.zeros(n, 3, dtype=torch.float64)
    x0[:, 2] = math.pi / 2 + 0.01 * torch.randn(n, generator=gen, dtype=torch.float64)
    t = torch.arange(k + 1, dtype=torch.float64) * DT
    jitter = torch.randn(n, M, 1, generator=gen, dtype=torch.float64)
    pos_y = torch.tensor(gaps)[None, :, None] + jitter + torch.tensor(speeds)[None, :, None] * t
    pos_x = torch.tensor(lateral)[None, :, None] + 0.2 * jitter + 0.0 * t
    neighbour_pos = torch.stack([pos_x.expand(n, M, k + 1), pos_y], dim=-1)
    neighbour_speed = torch.tensor(speeds, dtype=torch.float64)[None, :, None].expand(n, M, k + 1)
    z = z_range[0] + (z_range[1] - z_range[0]) * torch.rand(
        n, M, k + 1, generator=gen, dtype=torch.float64
    )
    if mask is None:
        mask = torch.ones(n, M, k + 1, dtype=torch.bool)
    line = torch.tensor(target_line, dtype=torch.float64).expand(n, 2)
    return scene_from_parts(
        x0,
        actions,
        neighbour_pos * mask[..., None],
        neighbour_speed * mask,
        mask,
        z * mask,
        line,
        torch.full((n,), LANE, dtype=torch.float64),
        torch.full((n,), sum(speeds) / M, dtype=torch.float64),
    )


def demonstrated_reward(scene: ScenarioBatch, theta) -> LinearReward:
    """A reward of all seven features with weights ``theta``, its normaliser fitted on the
    features of the scene's demonstrated actions (default FeatureConfig)."""
    config = FeatureConfig()
    states = rollout(scene.ego_states[:, 0], scene.ego_actions)
    raw = compute_features(states, scene.ego_actions, scene, config)
    weights = torch.tensor(theta, dtype=torch.float64)
    return LinearReward(weights, FEATURE_NAMES, config, FeatureNormaliser.fit(raw))
