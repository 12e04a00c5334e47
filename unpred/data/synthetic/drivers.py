"""Drawing the drivers and vehicles of one period: sizes, IDM and MOBIL parameters, erraticness.

Every array returned has one entry per vehicle of the period's pool, shape ``(P,)``; the pool
is drawn up front so that the simulation loop draws only per-step noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from unpred.data.synthetic.parameters import SyntheticConfig

CAR, TRUCK = 2, 3
"""NGSIM v_Class codes."""

KIND_NAMES = ("none", "weave", "speed", "both")
"""Erratic kinds by code 0..3."""


@dataclass
class DriverPool:
    """Static per-vehicle quantities, each of shape ``(P,)`` (SI units)."""

    v_class: np.ndarray  # int, CAR or TRUCK
    length: np.ndarray
    width: np.ndarray
    desired_speed: np.ndarray
    time_gap: np.ndarray
    max_accel: np.ndarray
    comf_decel: np.ndarray
    min_gap: np.ndarray
    politeness: np.ndarray
    kind: np.ndarray  # int, index into KIND_NAMES
    weave_amplitude: np.ndarray  # m, 0 unless weaving
    weave_period: np.ndarray  # s, 0 unless weaving
    speed_amplitude: np.ndarray  # m/s, 0 unless oscillating in speed
    speed_period: np.ndarray  # s, 0 unless oscillating in speed
    desired_lane: np.ndarray  # int, 0 for drivers without a lane goal
    decision_y: np.ndarray  # m, where the lane goal starts to count

    def __len__(self) -> int:
        return len(self.v_class)

    @property
    def erratic(self) -> np.ndarray:
        """``(P,)`` bool."""
        return self.kind > 0


def _truncnorm(rng: np.random.Generator, mean: float, std: float, size: int) -> np.ndarray:
    """Normal draws clipped to +-2.5 sd, and to positive values, so no driver is absurd."""
    draws = mean + std * np.clip(rng.standard_normal(size), -2.5, 2.5)
    return np.maximum(draws, 0.05 * mean)


def draw_pool(config: SyntheticConfig, rng: np.random.Generator, size: int) -> DriverPool:
    """``size`` vehicles with their drivers; trucks are never strategic about a left lane."""
    c = config
    truck = rng.random(size) < c.truck_fraction
    length = np.where(
        truck,
        rng.uniform(c.truck_length_min_m, c.truck_length_max_m, size),
        np.clip(_truncnorm(rng, c.car_length_mean_m, c.car_length_std_m, size), 3.0, 6.5),
    )
    width = np.where(
        truck, c.truck_width_m, _truncnorm(rng, c.car_width_mean_m, c.car_width_std_m, size)
    )
    desired_speed = np.where(
        truck,
        _truncnorm(rng, c.truck_desired_speed_mean, c.truck_desired_speed_std, size),
        _truncnorm(rng, c.car_desired_speed_mean, c.car_desired_speed_std, size),
    )
    time_gap = _truncnorm(rng, c.time_gap_mean_s, c.time_gap_std_s, size)
    time_gap = np.where(truck, time_gap * 1.2, time_gap)
    max_accel = _truncnorm(rng, c.max_accel_mean, c.max_accel_std, size)
    max_accel = np.where(truck, max_accel * c.truck_max_accel_mean / c.max_accel_mean, max_accel)
    comf_decel = _truncnorm(rng, c.comfortable_decel_mean, c.comfortable_decel_std, size)
    min_gap = _truncnorm(rng, c.min_gap_mean_m, c.min_gap_std_m, size)
    politeness = rng.uniform(0.0, c.politeness_max, size)

    kind, weave_amp, weave_per, speed_amp, speed_per = _draw_erratic(c, rng, size, width)

    first_truck_lane = c.n_lanes - c.truck_lanes + 1
    strategic = rng.random(size) < c.strategic_fraction
    lane_goal = np.where(
        truck,
        rng.integers(first_truck_lane, c.n_lanes + 1, size),
        rng.integers(1, c.n_lanes + 1, size),
    )
    desired_lane = np.where(strategic, lane_goal, 0)
    decision_y = rng.uniform(c.strategic_from_m, c.strategic_to_m, size)
    return DriverPool(
        v_class=np.where(truck, TRUCK, CAR),
        length=length,
        width=width,
        desired_speed=desired_speed,
        time_gap=time_gap,
        max_accel=max_accel,
        comf_decel=comf_decel,
        min_gap=min_gap,
        politeness=politeness,
        kind=kind,
        weave_amplitude=weave_amp,
        weave_period=weave_per,
        speed_amplitude=speed_amp,
        speed_period=speed_per,
        desired_lane=desired_lane,
        decision_y=decision_y,
    )


def _draw_erratic(
    c: SyntheticConfig, rng: np.random.Generator, size: int, width: np.ndarray
) -> tuple[np.ndarray, ...]:
    """Kind code, weave amplitude/period, speed amplitude/period, each ``(size,)``."""
    erratic = rng.random(size) < c.erratic_fraction
    u = rng.random(size)
    kind = np.where(
        u < c.erratic_weave_share,
        1,
        np.where(u < c.erratic_weave_share + c.erratic_speed_share, 2, 3),
    )
    kind = np.where(erratic, kind, 0)
    weaves = (kind == 1) | (kind == 3)
    oscillates = (kind == 2) | (kind == 3)
    weave_amp = rng.uniform(c.weave_amplitude_min_m, c.weave_amplitude_max_m, size)
    # A wide vehicle weaving fully would sweep into the next lane.
    weave_amp = np.where(
        width > 2.2, np.minimum(weave_amp, c.weave_amplitude_wide_max_m), weave_amp
    )
    weave_per = rng.uniform(c.weave_period_min_s, c.weave_period_max_s, size)
    speed_amp = rng.uniform(c.speed_amplitude_min_mps, c.speed_amplitude_max_mps, size)
    speed_per = rng.uniform(c.speed_period_min_s, c.speed_period_max_s, size)
    return (
        kind,
        np.where(weaves, weave_amp, 0.0),
        np.where(weaves, weave_per, 0.0),
        np.where(oscillates, speed_amp, 0.0),
        np.where(oscillates, speed_per, 0.0),
    )
