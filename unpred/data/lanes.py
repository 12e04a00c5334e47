"""Lane labels from lateral positions, for sources that do not record the lane.

Notation: N points, B lane edges ``b_0 < b_1 < ... < b_{B-1}`` (feet, NGSIM ``Local_X``),
so B - 1 lanes. Lane ``i`` (1 = leftmost, as NGSIM's ``Lane_ID``) is the half-open interval
``[b_{i-1}, b_i)``; a point outside ``[b_0, b_{B-1})`` gets label 0, meaning "not on a lane".
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from unpred.data.tracks import FEET, LANE_SPACING_RANGE_M
from unpred.utils.errors import ConfigError

OUTSIDE = 0
"""Lane label of a point left of the first edge or at/right of the last one."""


def check_boundaries(boundaries_ft: Sequence[float]) -> np.ndarray:
    """Return the lane edges as a float64 array ``(B,)``, or raise :class:`ConfigError`.

    Edges must be finite, at least two, strictly increasing (left to right), and lanes as
    wide as highway lanes in feet (median width in :data:`LANE_SPACING_RANGE_M` after
    conversion): edges written in metres would put most of a site off the lanes.
    """
    edges = np.asarray(list(boundaries_ft), dtype=np.float64)
    if edges.ndim != 1 or edges.size < 2:
        raise ConfigError(
            f"lane_boundaries_ft needs at least two edges (one lane), got {list(boundaries_ft)}"
        )
    if not np.all(np.isfinite(edges)):
        raise ConfigError(f"lane_boundaries_ft must be finite numbers, got {edges.tolist()}")
    if np.any(np.diff(edges) <= 0):
        raise ConfigError(
            f"lane_boundaries_ft must increase strictly from left to right, got {edges.tolist()}"
        )
    width_m = float(np.median(np.diff(edges))) * FEET
    low, high = LANE_SPACING_RANGE_M
    if not low <= width_m <= high:
        raise ConfigError(
            f"lane_boundaries_ft {edges.tolist()} make lanes {width_m:.2f} m wide (median; "
            f"expected {low:g}-{high:g} m): are they in feet?"
        )
    return edges


def infer_lanes(local_x_ft: np.ndarray, boundaries_ft: Sequence[float]) -> np.ndarray:
    """Lane label of each lateral position.

    Args:
        local_x_ft: ``(N,)`` lateral positions in feet (NaN allowed: it gets label 0).
        boundaries_ft: ``(B,)`` lane edges in feet, strictly increasing.

    Returns:
        ``(N,)`` int64 labels: ``i`` for ``b_{i-1} <= x < b_i`` (1 = leftmost lane),
        :data:`OUTSIDE` (0) for points off the lanes.

    The labels are raw: a car driving along an edge flips between the two lanes on every
    crossing, and debouncing them is the lane-change stage's job.
    """
    edges = check_boundaries(boundaries_ft)
    x = np.asarray(local_x_ft, dtype=np.float64)
    assert x.ndim == 1, f"local_x_ft must be (N,), got shape {x.shape}"
    # side="right" puts a point exactly on edge b_i into lane i + 1, the lane it opens.
    lanes = np.searchsorted(edges, x, side="right").astype(np.int64)
    lanes[(lanes == edges.size) | ~np.isfinite(x)] = OUTSIDE
    return lanes
