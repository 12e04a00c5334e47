"""Which scenario to weave: one whose neighbour is there throughout, with a full history."""

from __future__ import annotations

import pandas as pd
import torch

from unpred.data.scenarios import NEIGHBOUR_SLOTS, ScenarioBatch
from unpred.experiments.zigzag.measures import min_distance
from unpred.utils.errors import ConfigError, DataError


def _first_frames(tracks: pd.DataFrame) -> dict[tuple[str, str, int], int]:
    """First frame of every (dataset, period, vehicle_id) of ``tracks``."""
    first = tracks.groupby(["dataset", "period", "vehicle_id"], sort=False)["frame"].min()
    return {(str(d), str(p), int(v)): int(f) for (d, p, v), f in first.items()}


def _ineligible_reason(
    scenes: ScenarioBatch, i: int, slot: int, lead_frames: int, first: dict
) -> str | None:
    """Why scenario ``i`` cannot weave ``slot`` (None when it can)."""
    vehicle_id = int(scenes.neighbour_ids[i, slot])
    if vehicle_id < 0:
        return f"has no {NEIGHBOUR_SLOTS[slot]} neighbour"
    masked = int((~scenes.neighbour_mask[i, slot].bool()).sum())
    if masked:
        return f"misses its {NEIGHBOUR_SLOTS[slot]} neighbour at {masked} steps"
    needed = int(scenes.start_frame[i]) - lead_frames
    seen = first.get((str(scenes.dataset[i]), str(scenes.period[i]), vehicle_id))
    if seen is None:
        return f"has {NEIGHBOUR_SLOTS[slot]} vehicle {vehicle_id}, absent from the tracks table"
    if seen > needed:
        return (
            f"has {NEIGHBOUR_SLOTS[slot]} vehicle {vehicle_id} first seen at frame {seen}, "
            f"after frame {needed} where the first z step's history starts"
        )
    return None


def pick_scenario(
    scenes: ScenarioBatch,
    tracks: pd.DataFrame,
    slot: int,
    lead_frames: int,
    scenario: int | None = None,
) -> int:
    """The scenario to weave: ``scenario`` after checking it, else the eligible one whose
    neighbour comes closest to the human ego (where a weave can matter to the lane change).

    Eligible: neighbour ``slot`` present at every step 0..K and tracked from
    ``start_frame - lead_frames`` on (a full predictor history at the first z step). Raises
    :class:`ConfigError` for an index outside the batch, :class:`DataError` when the asked
    scenario, or every scenario, is not eligible.
    """
    n = scenes.num_scenarios
    first = _first_frames(tracks)
    if scenario is not None:
        if not 0 <= scenario < n:
            raise ConfigError(f"zigzag.scenario={scenario} is outside 0..{n - 1}")
        reason = _ineligible_reason(scenes, scenario, slot, lead_frames, first)
        if reason is not None:
            raise DataError(f"zigzag.scenario={scenario} {reason}", column="zigzag.scenario")
        return scenario
    eligible = [
        i for i in range(n) if _ineligible_reason(scenes, i, slot, lead_frames, first) is None
    ]
    if eligible:
        rows = torch.tensor(eligible)
        closest = min_distance(
            scenes.ego_states[rows],
            scenes.neighbour_pos[rows, slot],
            scenes.neighbour_mask[rows, slot],
        )
        return eligible[int(torch.argmin(closest))]
    raise DataError(
        f"none of the {n} scenarios has a {NEIGHBOUR_SLOTS[slot]} neighbour present at every "
        "step with a full history at the first z step; choose another zigzag.slot",
        column="zigzag.slot",
    )
