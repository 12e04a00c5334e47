"""Lane centrelines and lane width of lane-change scenarios (docs/method/data.md).

- Centreline: least-squares line x = a + b y through the positions of all vehicles labelled
  in the lane at any frame of the period, with |y - y_centre| <= band. Fewer than
  ``MIN_LINE_POINTS`` points, or points that do not spread in y, leave the line undetermined
  (NaN).
- Lane width w: at each state's y, the lateral gap between two lines times the cosine of their
  mean angle to the y axis (the perpendicular distance for parallel lines), averaged over the
  states.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from unpred.data.track_arrays import Tracks

MIN_LINE_POINTS = 20
"""Fewest points a centreline fit may rest on."""
MIN_LINE_SPREAD_M2 = 1e-6
"""Smallest variance of y (m^2) for which a line x = a + b y is determined."""


@dataclass(frozen=True)
class _LineBlock:
    """One (group, lane)'s points sorted by y, centred on their mean, with prefix sums."""

    y: np.ndarray  # (P,) y - mean_y, sorted
    mean_y: float
    mean_x: float
    prefix: np.ndarray  # (P + 1, 5) prefix sums of 1, y, x, y^2, x y (centred)


@dataclass(frozen=True)
class LineIndex:
    """Band-limited least-squares lines x = a + b y of every (group, lane).

    Each block's points are sorted by y once; the normal equations of any band then come from
    two binary searches into the prefix sums. Centring keeps the sums small, so the differences
    of prefix sums lose little precision.
    """

    lane_lo: int
    lanes: int
    blocks: dict[int, _LineBlock]

    @classmethod
    def build(cls, tracks: Tracks) -> LineIndex:
        lane_lo = int(tracks.lane.min(initial=0))
        lanes = int(tracks.lane.max(initial=0)) - lane_lo + 1
        block = tracks.segments.group * lanes + (tracks.lane - lane_lo)
        # Group rows by block (a radix sort when the codes are small), then sort each by y:
        # far faster than one lexsort with a float key.
        small = block.max(initial=0) < np.iinfo(np.int16).max
        order = np.argsort(block.astype(np.int16) if small else block, kind="stable")
        edges = np.flatnonzero(np.diff(block[order])) + 1
        blocks = {}
        for rows in np.split(order, edges) if len(order) else []:
            rows = rows[np.argsort(tracks.y[rows])]
            y, x = tracks.y[rows], tracks.x[rows]
            mean_y, mean_x = float(y.mean()), float(x.mean())
            y, x = y - mean_y, x - mean_x
            prefix = np.zeros((len(rows) + 1, 5))
            prefix[1:] = np.cumsum(np.stack([np.ones_like(y), y, x, y * y, x * y], 1), 0)
            blocks[int(block[rows[0]])] = _LineBlock(y, mean_y, mean_x, prefix)
        return cls(lane_lo, lanes, blocks)

    def fit(
        self, group: np.ndarray, lane: np.ndarray, y_centre: np.ndarray, band: float
    ) -> np.ndarray:
        """(N, 2) (a, b) of x = a + b y within y_centre +- band; NaN where undetermined."""
        lines = np.full((len(group), 2), np.nan)
        query_block = group * self.lanes + (lane - self.lane_lo)
        for code in np.unique(query_block).tolist():
            block = self.blocks.get(code)
            if block is None:
                continue
            queries = np.flatnonzero(query_block == code)
            centre = y_centre[queries] - block.mean_y
            lo = np.searchsorted(block.y, centre - band, side="left")
            hi = np.searchsorted(block.y, centre + band, side="right")
            n, sy, sx, syy, sxy = (block.prefix[hi] - block.prefix[lo]).T
            spread = n * syy - sy * sy
            ok = (n >= MIN_LINE_POINTS) & (spread > MIN_LINE_SPREAD_M2 * n * n)
            slope = np.where(ok, n * sxy - sy * sx, np.nan) / np.where(ok, spread, 1.0)
            intercept = (sx - slope * sy) / np.maximum(n, 1)
            # Back from centred coordinates: x - mean_x = intercept + slope (y - mean_y).
            lines[queries, 0] = block.mean_x + intercept - slope * block.mean_y
            lines[queries, 1] = slope
        return lines


def lane_width(origin: np.ndarray, target: np.ndarray, ego_y: np.ndarray) -> np.ndarray:
    """(N,) w from lines (N, 2) and the ego's y (N, K+1); any common frame gives the same w."""
    gap = (target[:, :1] - origin[:, :1]) + (target[:, 1:] - origin[:, 1:]) * ego_y
    mean_slope = 0.5 * (target[:, 1:] + origin[:, 1:])
    return (np.abs(gap) / np.sqrt(1.0 + mean_slope**2)).mean(axis=1)
