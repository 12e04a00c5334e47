"""Writing a simulated period as NGSIM files: the 18-column trajectories and two side files.

The trajectories file follows the original NGSIM ``trajectories-*.txt`` layout: no header,
right-aligned whitespace-separated columns, one row per vehicle and frame, sorted by
Vehicle_ID then Frame_ID, feet and ft/s, 10 Hz:

 1 Vehicle_ID   2 Frame_ID   3 Total_Frames   4 Global_Time (ms)   5 Local_X   6 Local_Y
 7 Global_X   8 Global_Y   9 v_Length   10 v_Width   11 v_Class   12 v_Vel   13 v_Acc
 14 Lane_ID   15 Preceding   16 Following   17 Space_Headway   18 Time_Headway

Local_X is the lateral position of the front centre from the left edge of lane 1, growing
to the right of travel; Local_Y is the FRONT's position along travel from the start of the
recorded section. Global_X/Y are the same points in a state-plane-like frame: the road runs
at ``global_heading_deg`` from the ``global_origin_ft``. Vehicle ids count from 1 in the
order vehicles first appear in the recording. Preceding/Following are the same-lane
neighbours in the recording (0 for none), Space_Headway the front-to-front distance to the
preceding vehicle (0 for none), Time_Headway that over the speed (9999.99 when stopped).

Formatting 1.5 million rows with Python's ``%`` or pandas takes tens of seconds, so the
table is built as one fixed-width byte array by integer arithmetic on whole columns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from unpred.data.synthetic.drivers import KIND_NAMES
from unpred.data.synthetic.parameters import SyntheticConfig
from unpred.data.synthetic.traffic import PeriodResult
from unpred.data.tracks import DT, FEET
from unpred.utils.artefacts import atomic_write_bytes

NGSIM_COLUMNS = (
    "Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "Local_X", "Local_Y", "Global_X",
    "Global_Y", "v_Length", "v_Width", "v_Class", "v_Vel", "v_Acc", "Lane_ID", "Preceding",
    "Following", "Space_Headway", "Time_Headway",
)  # fmt: skip
DECIMALS = (0, 0, 0, 0, 3, 3, 3, 3, 1, 1, 0, 2, 2, 0, 0, 0, 2, 2)
"""Digits after the point per column, as in the original files."""
NO_TIME_HEADWAY = 9999.99
"""NGSIM's Time_Headway of a stopped vehicle."""


@dataclass
class PeriodFiles:
    """The bytes of one period's three files."""

    trajectories: bytes
    erratic: bytes
    lane_changes: bytes


def fixed_width_table(
    columns: list[np.ndarray], decimals: tuple[int, ...], chunk_rows: int = 200_000
) -> bytes:
    """Rows of right-aligned numbers, ``decimals[j]`` digits after the point in column j.

    ``columns`` are ``(R,)`` arrays; each column is as wide as its longest value plus one
    leading space, and every row ends with a newline. Values are rounded half to even.
    Rows are formatted ``chunk_rows`` at a time to bound the memory of the intermediates.
    """
    assert len(columns) == len(decimals), (len(columns), len(decimals))
    n = len(columns[0])
    assert all(np.shape(c) == (n,) for c in columns), [np.shape(c) for c in columns]
    widths = [
        1 + int(_text_lengths(values, d).max()) if n else 2
        for values, d in zip(columns, decimals, strict=True)
    ]
    pieces = []
    for lo in range(0, n, chunk_rows):
        hi = min(lo + chunk_rows, n)
        out = np.full((hi - lo, sum(widths) + 1), ord(" "), dtype=np.uint8)
        out[:, -1] = ord("\n")
        end = 0
        for values, d, width in zip(columns, decimals, widths, strict=True):
            end += width
            _fill_column(out, end, _fixed_point(values[lo:hi], d), d)
        pieces.append(out.tobytes())
    return b"".join(pieces)


def _fixed_point(values: np.ndarray, d: int) -> np.ndarray:
    """round(value * 10^d) as int64: the digits to print, with the point put back later."""
    return np.rint(np.asarray(values, dtype=np.float64) * 10**d).astype(np.int64)


def _text_lengths(values: np.ndarray, d: int) -> np.ndarray:
    """Characters each value takes with ``d`` decimals: digits, point, sign."""
    ints = _fixed_point(values, d)
    return _digit_counts(np.abs(ints), d + 1) + (1 if d else 0) + (ints < 0)


def _digit_counts(mag: np.ndarray, minimum: int) -> np.ndarray:
    """Digits of each non-negative integer, at least ``minimum`` (the leading "0." digits)."""
    count = np.full(mag.shape, minimum, dtype=np.int64)
    k = minimum
    while True:
        more = mag >= 10**k
        if not more.any():
            return count
        count[more] = k + 1
        k += 1


def _fill_column(out: np.ndarray, end: int, ints: np.ndarray, d: int) -> None:
    """Write fixed-point ``ints`` right-aligned so that their last character is at ``end - 1``."""
    mag = np.abs(ints)
    n_digits = _digit_counts(mag, d + 1)
    pos = end - 1
    for k in range(int(n_digits.max()) if len(mag) else 0):
        if d and k == d:
            out[:, pos] = ord(".")
            pos -= 1
        digit = (mag // 10**k) % 10
        out[:, pos] = np.where(k < n_digits, ord("0") + digit, ord(" "))
        pos -= 1
    neg = np.flatnonzero(ints < 0)
    if neg.size:
        out[neg, end - 1 - n_digits[neg] - (1 if d else 0)] = ord("-")


def vehicle_ids(result: PeriodResult) -> np.ndarray:
    """``(P,)`` output id per pool index: 1, 2, ... by first appearance, 0 if never recorded."""
    ids = np.zeros(len(result.pool), dtype=np.int64)
    seen, first = np.unique(result.idx, return_index=True)
    ids[seen[np.argsort(first, kind="stable")]] = np.arange(1, seen.size + 1)
    return ids


def trajectories_bytes(result: PeriodResult, config: SyntheticConfig, period_index: int) -> bytes:
    """The period's rows in the NGSIM 18-column layout (see the module docstring)."""
    ids = vehicle_ids(result)
    vid = ids[result.idx]
    order = np.lexsort((result.frame, vid))
    vid = vid[order]
    pool_idx = result.idx[order]
    frame = result.frame[order]
    _, counts = np.unique(vid, return_counts=True)
    total_frames = np.repeat(counts, counts)

    pool = result.pool
    x = result.x[order] / FEET
    y = result.y_front[order] / FEET
    heading = math.radians(config.global_heading_deg)
    along = np.array([math.cos(heading), math.sin(heading)])
    right = np.array([along[1], -along[0]])  # travel direction turned clockwise
    gx = config.global_origin_ft[0] + y * along[0] + x * right[0]
    gy = config.global_origin_ft[1] + y * along[1] + x * right[1]
    time_ms = (
        config.start_time_ms
        + period_index * config.period_spacing_ms
        + (frame - 1) * int(round(DT * 1000))
    )
    speed = result.speed[order]
    preceding = result.preceding[order]
    has_preceding = preceding >= 0
    headway = np.where(has_preceding, result.headway[order], 0.0)
    time_headway = np.where(
        has_preceding,
        np.where(speed > 0.01, headway / np.maximum(speed, 0.01), NO_TIME_HEADWAY),
        0.0,
    )
    following = result.following[order]
    columns = [
        vid,
        frame,
        total_frames,
        time_ms,
        x,
        y,
        gx,
        gy,
        pool.length[pool_idx] / FEET,
        pool.width[pool_idx] / FEET,
        pool.v_class[pool_idx],
        speed / FEET,
        result.accel[order] / FEET,
        result.lane[order],
        np.where(has_preceding, ids[np.maximum(preceding, 0)], 0),
        np.where(following >= 0, ids[np.maximum(following, 0)], 0),
        headway / FEET,
        time_headway,
    ]
    return fixed_width_table(columns, DECIMALS)


def erratic_bytes(result: PeriodResult) -> bytes:
    """CSV of every recorded vehicle: vehicle_id, erratic, kind, amplitude, period, ...

    amplitude (m) and period (s) describe the lateral weave, speed_amplitude (m/s) and
    speed_period (s) the speed oscillation; all 0 where the driver does not do it.
    """
    ids = vehicle_ids(result)
    recorded = np.flatnonzero(ids > 0)
    recorded = recorded[np.argsort(ids[recorded])]
    pool = result.pool
    lines = ["vehicle_id,erratic,kind,amplitude,period,speed_amplitude,speed_period"]
    for i in recorded:
        kind = int(pool.kind[i])
        lines.append(
            f"{ids[i]},{int(kind > 0)},{KIND_NAMES[kind]},{pool.weave_amplitude[i]:.3f},"
            f"{pool.weave_period[i]:.3f},{pool.speed_amplitude[i]:.3f},{pool.speed_period[i]:.3f}"
        )
    return ("\n".join(lines) + "\n").encode()


def lane_changes_bytes(result: PeriodResult) -> bytes:
    """CSV of every Lane_ID flip in the recording, the ground truth of the lane changes.

    Columns: vehicle_id, frame (first frame in the new lane), from_lane, to_lane,
    duration_s (of the whole lateral move), involved_erratic (the target lane's leader or
    follower was erratic when the move was decided), start_frame (when the move began, may
    precede the recording), target_preceding, target_following (their ids at that moment,
    0 for none or not recorded).
    """
    ids = vehicle_ids(result)
    ev = result.flip_event
    order = np.lexsort((result.flip_frame, ids[result.flip_idx]))
    lines = [
        "vehicle_id,frame,from_lane,to_lane,duration_s,involved_erratic,start_frame,"
        "target_preceding,target_following"
    ]
    for j in order:
        e = ev[j]
        leader, follower = result.ev_leader[e], result.ev_follower[e]
        lines.append(
            f"{ids[result.flip_idx[j]]},{result.flip_frame[j]},{result.flip_from[j]},"
            f"{result.flip_to[j]},{result.ev_duration[e]:.1f},{int(result.ev_involved[e])},"
            f"{result.ev_start[e]},{ids[leader] if leader >= 0 else 0},"
            f"{ids[follower] if follower >= 0 else 0}"
        )
    return ("\n".join(lines) + "\n").encode()


def period_files(result: PeriodResult, config: SyntheticConfig, period_index: int) -> PeriodFiles:
    return PeriodFiles(
        trajectories=trajectories_bytes(result, config, period_index),
        erratic=erratic_bytes(result),
        lane_changes=lane_changes_bytes(result),
    )


def write_period_files(files: PeriodFiles, out_dir: Path, period: str) -> dict[str, Path]:
    """Write atomically; returns {"trajectories-t0": path, ...} keyed by file stem."""
    paths = {
        f"trajectories-{period}": (out_dir / f"trajectories-{period}.txt", files.trajectories),
        f"erratic-{period}": (out_dir / f"erratic-{period}.csv", files.erratic),
        f"lane_changes-{period}": (out_dir / f"lane_changes-{period}.csv", files.lane_changes),
    }
    for path, data in paths.values():
        atomic_write_bytes(path, data)
    return {key: path for key, (path, _) in paths.items()}
