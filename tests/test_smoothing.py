"""Symmetric EMA (known answers, edge behaviour) and kinematics (exact unicycle rollout)."""

import math

import numpy as np
import pandas as pd
import pytest

from unpred.data.smoothing import (
    ALONG_ROAD,
    kinematics,
    smooth_tracks,
    symmetric_ema,
    symmetric_ema_segments,
)
from unpred.data.tracks import DT
from unpred.utils.errors import ConfigError, DataError


def ema_by_definition(values: np.ndarray, width: float) -> np.ndarray:
    """docs/method/data.md#smoothing-and-derivatives written out as a double loop."""
    n = len(values)
    out = np.empty(n)
    for i in range(n):
        reach = min(3 * width, i, n - 1 - i)
        ks = [k for k in range(n) if abs(i - k) <= reach]
        w = np.array([math.exp(-abs(i - k) / width) for k in ks])
        out[i] = (w * values[ks]).sum() / w.sum()
    return out


def rollout(x0: float, y0: float, psi0: float, speed: np.ndarray, turn_rate: np.ndarray):
    """Unicycle positions and headings after each of the given actions, each (len + 1,)."""
    xs, ys, psis = [x0], [y0], [psi0]
    for v, omega in zip(speed, turn_rate, strict=True):
        xs.append(xs[-1] + DT * v * math.cos(psis[-1]))
        ys.append(ys[-1] + DT * v * math.sin(psis[-1]))
        psis.append(psis[-1] + DT * omega)
    return np.array(xs), np.array(ys), np.array(psis)


def test_ema_hand_computed_small_case():
    values = np.array([0.0, 1.0, 0.0, 3.0, 0.0, 0.0, 2.0])
    e1, e2, e3 = math.exp(-1), math.exp(-2), math.exp(-3)
    expected = [
        0.0,  # reach 0: kept
        (1.0 + 0.0 * e1 + 0.0 * e1) / (1 + 2 * e1),  # reach 1: samples 0..2
        (0.0 + (1.0 + 3.0) * e1 + (0.0 + 0.0) * e2) / (1 + 2 * e1 + 2 * e2),  # reach 2: 0..4
        (3.0 + (0.0 + 0.0) * e1 + (1.0 + 0.0) * e2 + (0.0 + 2.0) * e3)
        / (1 + 2 * e1 + 2 * e2 + 2 * e3),  # reach 3 = 3D: full window 0..6
        (0.0 + (3.0 + 0.0) * e1 + (0.0 + 2.0) * e2) / (1 + 2 * e1 + 2 * e2),  # reach 2: 2..6
        (0.0 + (0.0 + 2.0) * e1) / (1 + 2 * e1),  # reach 1: 4..6
        2.0,  # last: kept
    ]
    np.testing.assert_allclose(symmetric_ema(values, 1.0), expected, rtol=0, atol=1e-14)


@pytest.mark.parametrize("width", [0.7, 1.0, 5.0, 2.5])
def test_ema_matches_definition_on_noise(width):
    values = np.random.default_rng(0).normal(size=60)
    np.testing.assert_allclose(
        symmetric_ema(values, width), ema_by_definition(values, width), rtol=0, atol=1e-12
    )


def test_ema_keeps_constant_and_linear_signals_up_to_the_ends():
    k = np.arange(80, dtype=float)
    np.testing.assert_allclose(symmetric_ema(np.full(80, 3.5), 5.0), 3.5, rtol=0, atol=1e-12)
    # The window stays symmetric about i even where it shrinks, so a line is reproduced exactly
    # at every sample, ends included (an asymmetric truncation would bend it there).
    line = 2.0 + 0.37 * k
    np.testing.assert_allclose(symmetric_ema(line, 5.0), line, rtol=0, atol=1e-11)


def test_ema_of_quadratic_is_biased_by_the_window_variance():
    k = np.arange(80, dtype=float)
    smoothed = symmetric_ema(k**2, 5.0)
    assert smoothed[0] == 0.0 and smoothed[-1] == 79.0**2
    # Full window (reach 15): sum_j w_j (i + j)^2 / sum w = i^2 + sum w j^2 / sum w.
    j = np.arange(-15, 16)
    w = np.exp(-np.abs(j) / 5.0)
    assert smoothed[40] == pytest.approx(40.0**2 + (w * j**2).sum() / w.sum(), abs=1e-9)
    # Reach 2 at i = 2: the bias is that of the 5-sample window only.
    j2 = np.arange(-2, 3)
    w2 = np.exp(-np.abs(j2) / 5.0)
    assert smoothed[2] == pytest.approx(4.0 + (w2 * j2**2).sum() / w2.sum(), abs=1e-12)


def test_ema_segments_do_not_mix_tracks():
    rng = np.random.default_rng(1)
    pieces = [rng.normal(size=n) for n in (1, 2, 31, 7, 100)]
    flat = symmetric_ema_segments(
        np.concatenate(pieces), np.array([0, 1, 3, 34, 41]), np.array([1, 2, 31, 7, 100]), 5.0
    )
    expected = np.concatenate([ema_by_definition(p, 5.0) for p in pieces])
    np.testing.assert_allclose(flat, expected, rtol=0, atol=1e-12)


def test_ema_width_zero_is_identity_and_negative_is_refused():
    values = np.array([1.0, 5.0, 2.0])
    np.testing.assert_array_equal(symmetric_ema(values, 0.0), values)
    with pytest.raises(ConfigError):
        symmetric_ema(values, -1.0)


def stop_and_go_track(n: int = 1200, seed: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Noisy raw positions: cruising, braking to a standstill (held exactly), pulling away."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    speed = np.clip(15.0 - 3.0 * np.maximum(t - 20.0, 0.0), 0.0, None)
    speed[t > 50.0] = np.clip(2.0 * (t[t > 50.0] - 50.0), 0.0, 20.0)
    y = np.concatenate([[0.0], np.cumsum(speed[:-1] * DT)])
    x = 1.8 + 0.5 * np.sin(0.3 * t) + rng.normal(scale=0.3, size=n)
    y = y + rng.normal(scale=0.3, size=n)
    standing = (t > 30.0) & (t < 48.0)
    x[standing], y[standing] = x[standing][0], y[standing][0]
    return x, y


def test_rollout_reproduces_smoothed_positions_over_long_noisy_stop_and_go_track():
    x_raw, y_raw = stop_and_go_track()
    x, y = symmetric_ema(x_raw, 5.0), symmetric_ema(y_raw, 5.0)
    heading, speed, turn_rate = kinematics(x, y, DT)
    xs, ys, psis = rollout(x[0], y[0], heading[0], speed[:-1], turn_rate[:-1])
    assert np.abs(xs - x).max() < 1e-6 and np.abs(ys - y).max() < 1e-6
    np.testing.assert_allclose(psis, heading, rtol=0, atol=1e-9)
    # The standing stretch has (numerically) zero steps: heading held, no turning, no speed.
    t = np.arange(len(x)) * DT
    inner = (t > 32.0) & (t < 46.0)
    assert np.ptp(heading[inner]) == 0.0 and np.all(turn_rate[inner] == 0.0)
    assert np.all(speed[inner] < 1e-7)


def test_kinematics_known_values_and_last_frame():
    # Steps: (3, 4) then (0, 5) then (-5, 0).
    x = np.array([0.0, 3.0, 3.0, -2.0])
    y = np.array([0.0, 4.0, 9.0, 9.0])
    heading, speed, turn_rate = kinematics(x, y, DT)
    np.testing.assert_allclose(speed, [50.0, 50.0, 50.0, 50.0])
    np.testing.assert_allclose(heading, [math.atan2(4, 3), math.pi / 2, math.pi, math.pi])
    np.testing.assert_allclose(
        turn_rate, [(math.pi / 2 - math.atan2(4, 3)) / DT, (math.pi / 2) / DT, 0.0, 0.0]
    )


def test_heading_is_unwrapped_through_several_turns():
    t = np.arange(400) * DT
    radius, rate = 20.0, 0.4  # 16 rad of turning: the atan2 branch cut is crossed twice
    x, y = radius * np.cos(rate * t), radius * np.sin(rate * t)
    heading, speed, turn_rate = kinematics(x, y, DT)
    assert np.abs(np.diff(heading)).max() < 0.1
    assert heading[-2] - heading[0] == pytest.approx(rate * t[-2], abs=1e-9)
    np.testing.assert_allclose(heading[0] + DT * np.cumsum(turn_rate[:-1]), heading[1:], atol=1e-9)
    np.testing.assert_allclose(turn_rate[:-2], rate, rtol=1e-9)


def test_standing_frames_take_the_next_heading_and_a_still_track_heads_along_the_road():
    heading, speed, _ = kinematics(np.array([1.0, 1.0, 1.0, 2.0]), np.array([5.0, 5.0, 5.0, 5.0]))
    np.testing.assert_allclose(heading, 0.0)
    np.testing.assert_allclose(speed, [0.0, 0.0, 10.0, 10.0])
    heading, speed, turn_rate = kinematics(np.zeros(3), np.zeros(3))
    np.testing.assert_array_equal(heading, ALONG_ROAD)
    np.testing.assert_array_equal(speed, 0.0)
    heading, speed, turn_rate = kinematics(np.array([4.0]), np.array([2.0]))
    assert heading.tolist() == [ALONG_ROAD] and speed.tolist() == [0.0]


def tracks_table(pieces: list[tuple[str, str, int, int, np.ndarray, np.ndarray]]) -> pd.DataFrame:
    rows = []
    for dataset, period, vid, first, x, y in pieces:
        rows.append(
            pd.DataFrame(
                {
                    "dataset": dataset,
                    "period": period,
                    "vehicle_id": vid,
                    "frame": np.arange(first, first + len(x)),
                    "x": x,
                    "y": y,
                    "lane": 2,
                    "length": 4.5,
                    "width": 1.8,
                    "v_class": 2,
                }
            )
        )
    return pd.concat(rows, ignore_index=True)


def test_smooth_tracks_per_vehicle_sorted_and_raw_kept():
    rng = np.random.default_rng(5)
    pieces = [
        ("us101", "t1", 7, 100, rng.normal(size=50), np.cumsum(rng.uniform(1, 2, 50))),
        ("us101", "t0", 7, 3, rng.normal(size=40), np.cumsum(rng.uniform(1, 2, 40))),
        ("us101", "t0", 2, 10, rng.normal(size=3), np.cumsum(rng.uniform(1, 2, 3))),
        ("i80", "t0", 9, 0, rng.normal(size=60), np.cumsum(rng.uniform(1, 2, 60))),
    ]
    raw = tracks_table(pieces).sample(frac=1.0, random_state=0)  # shuffled rows
    out = smooth_tracks(raw, smoothing_s=0.5)
    keys = list(zip(out["dataset"], out["period"], out["vehicle_id"], out["frame"], strict=True))
    assert keys == sorted(keys)
    for dataset, period, vid, _, x, y in pieces:
        one = out[(out.dataset == dataset) & (out.period == period) & (out.vehicle_id == vid)]
        np.testing.assert_allclose(one["x_raw"], x)
        np.testing.assert_allclose(one["x"], ema_by_definition(x, 5.0), atol=1e-12)
        np.testing.assert_allclose(one["y"], ema_by_definition(y, 5.0), atol=1e-12)
        heading, speed, turn_rate = kinematics(one["x"].to_numpy(), one["y"].to_numpy())
        np.testing.assert_allclose(one["heading"], heading)
        np.testing.assert_allclose(one["speed"], speed)
        np.testing.assert_allclose(one["turn_rate"], turn_rate)


def test_smooth_tracks_refuses_gaps_and_missing_columns():
    table = tracks_table([("us101", "t0", 1, 0, np.zeros(5), np.arange(5.0))])
    table.loc[3:, "frame"] += 3  # frames 0, 1, 2, 6, 7
    with pytest.raises(DataError) as err:
        smooth_tracks(table)
    assert err.value.column == "frame" and err.value.row == 3
    with pytest.raises(DataError, match="missing column"):
        smooth_tracks(table.drop(columns=["y"]))
    table = tracks_table([("us101", "t0", 1, 0, np.zeros(5), np.arange(5.0))])
    table.loc[2, "x"] = np.nan
    with pytest.raises(DataError) as err:
        smooth_tracks(table)
    assert err.value.column == "x" and err.value.row == 2


def test_smoothing_a_smoothed_table_again_starts_from_the_raw_positions():
    rng = np.random.default_rng(8)
    raw = tracks_table([("us101", "t0", 1, 0, rng.normal(size=40), np.cumsum(rng.random(40)))])
    once = smooth_tracks(raw, smoothing_s=0.5)
    again = smooth_tracks(once, smoothing_s=0.3)
    np.testing.assert_array_equal(again["x_raw"], raw["x"])
    np.testing.assert_allclose(again["x"], ema_by_definition(raw["x"].to_numpy(), 3.0), atol=1e-12)
