"""What the experiment compares: nearest approach to the weaving car, and its mean z.

Distances are centre to centre, |p_k(ego) - p_k(neighbour)|, minimised over the steps
k = 1..K where the neighbour is present.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from unpred.data.scenarios import ScenarioBatch


def min_distance(ego_states: Tensor, neighbour_pos: Tensor, mask: Tensor) -> Tensor:
    """(N,) smallest centre distance over steps 1..K where the neighbour is present (nan: never).

    ego_states (N, K+1, 3) or (N, K+1, 2), neighbour_pos (N, K+1, 2), mask (N, K+1) bool.
    """
    gap = torch.linalg.vector_norm(ego_states[:, 1:, :2] - neighbour_pos[:, 1:], dim=-1)
    gap = torch.where(mask[:, 1:].bool(), gap, torch.inf)
    nearest = gap.amin(dim=1)
    return torch.where(torch.isinf(nearest), torch.nan, nearest)


def mean_z(scene: ScenarioBatch, slot: int) -> float:
    """Mean z of neighbour ``slot`` of a one-scenario batch over the steps it is present."""
    present = scene.neighbour_mask[0, slot]
    if not present.any():
        return math.nan
    return float(scene.z[0, slot][present].double().mean())
