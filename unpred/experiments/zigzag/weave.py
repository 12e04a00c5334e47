"""The weave: one neighbour's lateral offset, on the tracks table and on one scenario.

Notation as in :mod:`unpred.experiments.zigzag`. The weave, on the woven vehicle's rows at
frames f >= f_w, with t = (f - f_w) dt:

    x(f) += A r(t / T) sin(2 pi t / T),   r(u) = 10 u^3 - 15 u^4 + 6 u^5 on [0, 1], 1 after,

a quintic smoothstep ramp-in over the first period: the offset and its first two time
derivatives are 0 at f_w and continuous at f_w + T/dt, so the woven car's position, heading and
turn rate do not jump. The first z step k = 0 predicts from frame f_0 - n with a history back
to f_0 - n - H; the weave starts one ramp earlier, f_w = f_0 - n - H - ceil(T / dt), so every
history the predictor sees in the scenario is woven at full amplitude.

What the woven tracks table changes (``weave_tracks``), on that one vehicle only:
- ``x`` (the smoothed lateral position) gets the offset, and so does ``x_raw`` when present, so
  that the measurement noise (``x_raw - x``) is the recorded one;
- ``heading``, ``speed`` and ``turn_rate``, when present, are recomputed from the woven
  positions by :func:`unpred.data.smoothing.kinematics`, the definition of the tracks table
  (the unicycle rolled from the first frame reproduces the positions);
- ``y`` and the ``lane`` label stay as recorded: a weave of A below half a lane width keeps
  the car's centre in its lane, where the label is right; ``run_zigzag`` warns of a larger one.

The woven scenario (``weave_scene``) replays the woven positions and speeds of that neighbour
slot; everything else, the desired speed v_d included, is the original scenario's, so the
neighbour's path is the only difference between the two plans of a reward.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pandas as pd
import torch

from unpred.data.scenarios import NEIGHBOUR_SLOTS, ScenarioBatch
from unpred.data.smoothing import kinematics
from unpred.data.tracks import DT
from unpred.utils.errors import ConfigError, DataError

_KINEMATIC_COLUMNS = ("heading", "speed", "turn_rate")


def weave_offset(
    frames: np.ndarray, from_frame: int, amplitude_m: float, period_s: float
) -> np.ndarray:
    """Lateral offset (n,) in m at ``frames (n,)``: 0 before ``from_frame``, then ramped sine."""
    t = (np.asarray(frames, dtype=np.float64) - from_frame) * DT
    u = np.clip(t / period_s, 0.0, 1.0)
    ramp = u**3 * (10.0 - 15.0 * u + 6.0 * u**2)
    return np.where(t >= 0, amplitude_m * ramp * np.sin(2 * np.pi * t / period_s), 0.0)


def weave_start_frame(start_frame: int, lead_frames: int, period_s: float) -> int:
    """f_w = f_0 - lead - ceil(T / dt): the weave is at full amplitude from f_0 - lead on.

    ``lead_frames`` is how far before the scenario's first frame the first z step's history
    reaches (n + H, see the module docstring).
    """
    return int(start_frame) - int(lead_frames) - math.ceil(period_s / DT - 1e-9)


def _vehicle_rows(tracks: pd.DataFrame, dataset: str, period: str, vehicle_id: int) -> np.ndarray:
    """Positions (n,) of the vehicle's rows in ``tracks``, in frame order."""
    match = (
        (tracks["dataset"].astype(str).to_numpy() == str(dataset))
        & (tracks["period"].astype(str).to_numpy() == str(period))
        & (tracks["vehicle_id"].to_numpy() == int(vehicle_id))
    )
    rows = np.flatnonzero(match)
    if rows.size == 0:
        raise DataError(
            f"vehicle {vehicle_id} of {dataset} {period} is not in the tracks table",
            column="vehicle_id",
        )
    return rows[np.argsort(tracks["frame"].to_numpy()[rows], kind="stable")]


def weave_tracks(
    tracks: pd.DataFrame,
    dataset: str,
    period: str,
    vehicle_id: int,
    amplitude_m: float,
    period_s: float,
    from_frame: int,
) -> pd.DataFrame:
    """A copy of ``tracks`` in which one vehicle weaves from ``from_frame`` on (module docstring).

    Only that vehicle's ``x`` (and ``x_raw``) and, where the table has them, its ``heading``,
    ``speed`` and ``turn_rate`` change. Raises :class:`DataError` if the vehicle is absent or
    its frames are not consecutive.
    """
    rows = _vehicle_rows(tracks, dataset, period, vehicle_id)
    frames = tracks["frame"].to_numpy(dtype=np.int64)[rows]
    if np.any(np.diff(frames) != 1):
        raise DataError(
            f"frames of vehicle {vehicle_id} of {dataset} {period} are not consecutive",
            column="frame",
        )
    offset = weave_offset(frames, from_frame, amplitude_m, period_s)
    out = tracks.copy()
    column = out.columns.get_loc
    x = tracks["x"].to_numpy(dtype=np.float64)[rows] + offset
    y = tracks["y"].to_numpy(dtype=np.float64)[rows]
    out.iloc[rows, column("x")] = x
    if "x_raw" in out.columns:
        out.iloc[rows, column("x_raw")] = tracks["x_raw"].to_numpy(np.float64)[rows] + offset
    derived = dict(zip(_KINEMATIC_COLUMNS, kinematics(x, y, DT), strict=True))
    for name, values in derived.items():
        if name in out.columns:
            out.iloc[rows, column(name)] = values
    return out


def _slot_index(slot: str | int) -> int:
    if isinstance(slot, str):
        if slot not in NEIGHBOUR_SLOTS:
            raise ConfigError(f"slot {slot!r}; expected one of {NEIGHBOUR_SLOTS}")
        return NEIGHBOUR_SLOTS.index(slot)
    if not 0 <= int(slot) < len(NEIGHBOUR_SLOTS):
        raise ConfigError(f"slot {slot} is outside 0..{len(NEIGHBOUR_SLOTS) - 1}")
    return int(slot)


def weave_scene(
    scene: ScenarioBatch, index: int, slot: str | int, woven_tracks: pd.DataFrame
) -> ScenarioBatch:
    """Scenario ``index`` of ``scene`` (a batch of 1) with neighbour ``slot`` replayed from
    ``woven_tracks``.

    The slot's positions (minus the scenario's ``offset``) and speeds at steps 0..K are read off
    ``woven_tracks`` where the slot is present (masked steps stay 0, as at extraction); every
    other field, z included, is the original's (recompute z with
    :func:`unpred.unpredictability.measure.compute_z`).
    Raises :class:`DataError` if the woven tracks
    lack the vehicle at a present step.
    """
    if not 0 <= index < scene.num_scenarios:
        raise ConfigError(f"scenario index {index} is outside 0..{scene.num_scenarios - 1}")
    m = _slot_index(slot)
    one = scene.select([index])
    vehicle_id = int(one.neighbour_ids[0, m])
    if vehicle_id < 0:
        raise DataError(f"scenario {index} has no {NEIGHBOUR_SLOTS[m]} neighbour", column="slot")
    missing_columns = [c for c in ("x", "y", "speed") if c not in woven_tracks.columns]
    if missing_columns:
        raise DataError(f"woven tracks lack column(s) {missing_columns}", column=missing_columns[0])
    rows = _vehicle_rows(woven_tracks, one.dataset[0], one.period[0], vehicle_id)
    track = woven_tracks.iloc[rows].set_index("frame")
    frames = int(one.start_frame[0]) + np.arange(one.horizon + 1)
    present = one.neighbour_mask[0, m].cpu().numpy()
    missing = present & ~np.isin(frames, track.index.to_numpy())
    if missing.any():
        raise DataError(
            f"woven tracks lack vehicle {vehicle_id} at frame {frames[missing][0]}, "
            f"where scenario {index} replays it",
            column="frame",
        )
    window = track.reindex(frames)
    xy = window[["x", "y"]].to_numpy(dtype=np.float64) - one.offset[0].cpu().numpy()
    xy = np.where(present[:, None], xy, 0.0)
    speed = np.where(present, window["speed"].to_numpy(dtype=np.float64), 0.0)
    pos = one.neighbour_pos.clone()
    speeds = one.neighbour_speed.clone()
    pos[0, m] = torch.from_numpy(xy).to(pos)
    speeds[0, m] = torch.from_numpy(speed).to(speeds)
    return replace(one, neighbour_pos=pos, neighbour_speed=speeds)
