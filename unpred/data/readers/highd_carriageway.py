"""One highD carriageway: its lane markings, the map into the scenario frame and its lanes.

See :mod:`unpred.data.readers.highd` for the image frame of the files and the scenario frame
of the output: per driving direction, x = 0 is the median-side marking, x grows to the right
of the direction of travel and y along it; lane 1 is the lane next to the median.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

UPPER, LOWER = 1, 2
"""highD drivingDirection values: upper carriageway (toward -X), lower one (toward +X)."""


@dataclass(frozen=True)
class Carriageway:
    """One driving direction of a recording and its map into the scenario frame.

    ``markings`` are the image Y of its lane markings, ascending, shape (L + 1,) for L lanes.
    """

    direction: int
    markings: np.ndarray

    @property
    def n_lanes(self) -> int:
        return len(self.markings) - 1

    @property
    def _median_y(self) -> float:
        return float(self.markings[-1] if self.direction == UPPER else self.markings[0])

    def to_scenario(self, xc: np.ndarray, yc: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Image centre (Xc, Yc), each (N,), -> scenario (x lateral, y longitudinal), each (N,)."""
        xc = np.asarray(xc, dtype=np.float64)
        yc = np.asarray(yc, dtype=np.float64)
        if self.direction == UPPER:
            return self._median_y - yc, -xc
        return yc - self._median_y, xc.copy()

    def lateral_markings(self) -> np.ndarray:
        """Scenario x of the markings, ascending from 0 at the median side, shape (L + 1,)."""
        x, _ = self.to_scenario(np.zeros(len(self.markings)), self.markings)
        return np.sort(x)

    def lane_of(self, x: np.ndarray) -> np.ndarray:
        """Lane (1 = median side .. L) of scenario lateral positions ``x`` (N,); 0 or L + 1 for
        positions beyond the outer markings. A centre exactly on a marking counts to the lane
        on its right."""
        return np.searchsorted(self.lateral_markings(), np.asarray(x), side="right").astype(
            np.int64
        )

    def highd_lane_id(self, lane: np.ndarray, n_upper_lanes: int) -> np.ndarray:
        """The laneId highD writes for ``lane`` (N,) if it numbers the areas from the top, the
        median being one area; used only to check the files, never to label lanes."""
        lane = np.asarray(lane, dtype=np.int64)
        if self.direction == UPPER:
            return n_upper_lanes + 2 - lane
        return n_upper_lanes + 2 + lane
