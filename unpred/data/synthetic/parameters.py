"""Every knob of the synthetic world, with its default and unit.

:class:`SyntheticConfig` is the schema of ``data.generator`` (conf/data/synthetic.yaml): the
commands compose it, so an unknown key or a value of the wrong type fails before anything
runs, and ``unpred.utils.options.build(SyntheticConfig, mapping, "data.generator")`` builds
it from a mapping. Values that cannot work raise :class:`ConfigError` with the key's name.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

from unpred.utils.errors import ConfigError


@dataclass
class PeriodConfig:
    """Traffic demand of one period.

    - inflow_veh_h: vehicles per hour over all lanes arriving upstream of the road
    - bottleneck_speed_mps: speed limit of the zone downstream of the recorded section
      (None: no bottleneck). Congestion in the recorded section is the queue that forms
      behind it once the inflow exceeds what it lets through.
    """

    inflow_veh_h: float
    bottleneck_speed_mps: float | None = None


def _default_periods() -> dict[str, PeriodConfig]:
    # Rising inflow against a tightening downstream bottleneck: free flow, dense, congested.
    return {
        "t0": PeriodConfig(inflow_veh_h=6000.0, bottleneck_speed_mps=None),
        "t1": PeriodConfig(inflow_veh_h=10000.0, bottleneck_speed_mps=17.0),
        "t2": PeriodConfig(inflow_veh_h=11000.0, bottleneck_speed_mps=9.0),
    }


@dataclass(frozen=True)
class SyntheticConfig:
    """Parameters of the synthetic world (SI units: m, s, m/s, m/s^2)."""

    # --- run
    seed: int = 0  # one seed for the whole world; each period draws from its own stream
    planted_effect: bool = True  # lane changers keep extra distance from erratic neighbours
    duration_s: float = 180.0  # recorded time per period (NGSIM has 900)
    preroll_s: float = 60.0  # simulated before recording starts, so traffic is steady
    periods: dict[str, PeriodConfig] = field(default_factory=_default_periods)

    # --- road: lanes numbered 1 (leftmost) .. n_lanes; y = 0 is the start of the recording
    n_lanes: int = 5
    lane_width_m: float = 3.7
    recorded_length_m: float = 600.0  # only vehicles whose front is in [0, this] are written
    warmup_length_m: float = 300.0  # vehicles enter this far upstream of the recording
    exit_length_m: float = 400.0  # road continues this far past it (bottleneck lives here)
    bottleneck_start_m: float = 150.0  # the bottleneck's limit holds from here past the end
    bottleneck_ramp_m: float = 100.0  # drivers adapt their desired speed over this distance
    bottleneck_decel: float = 1.5  # and brake for the limit at this deceleration

    # --- vehicles (sizes like NGSIM US-101's)
    truck_fraction: float = 0.06
    car_length_mean_m: float = 4.6
    car_length_std_m: float = 0.5
    car_width_mean_m: float = 1.85
    car_width_std_m: float = 0.12
    truck_length_min_m: float = 9.0
    truck_length_max_m: float = 17.0
    truck_width_m: float = 2.5
    truck_lanes: int = 2  # trucks enter in the rightmost this many lanes

    # --- IDM drivers: mean and standard deviation of truncated normals (+-2.5 sd)
    car_desired_speed_mean: float = 34.0
    car_desired_speed_std: float = 3.0
    truck_desired_speed_mean: float = 26.0
    truck_desired_speed_std: float = 1.5
    time_gap_mean_s: float = 1.3
    time_gap_std_s: float = 0.25
    max_accel_mean: float = 1.4
    max_accel_std: float = 0.3
    truck_max_accel_mean: float = 0.7
    comfortable_decel_mean: float = 2.0
    comfortable_decel_std: float = 0.4
    min_gap_mean_m: float = 2.0
    min_gap_std_m: float = 0.4
    max_decel: float = 9.0  # physical braking limit

    # --- MOBIL lane changes
    politeness_max: float = 0.5  # politeness ~ U(0, this)
    lc_threshold: float = 0.1  # incentive needed to change lanes (m/s^2)
    lc_safe_decel: float = 3.0  # the new follower may have to brake at most this hard
    lc_min_gap_m: float = 2.0  # bumper-to-bumper gap needed ahead and behind
    lc_eval_interval_s: float = 0.5  # mean time between a driver's lane-change evaluations
    lc_cooldown_s: float = 3.0  # no new manoeuvre this soon after the last one ended
    lc_relax_min: float = 0.4  # a driver cut in on tolerates this fraction of its time gap
    relax_time_s: float = 12.0  # ... and returns to its own time gap over this time
    lc_duration_min_s: float = 3.0  # lateral move lasts U(min, max)
    lc_duration_max_s: float = 7.0
    strategic_fraction: float = 0.9  # drivers who want a given lane by some point
    strategic_bias: float = 1.5  # incentive toward that lane once the point is passed (m/s^2)
    strategic_from_m: float = 0.0  # the point is drawn uniformly in [from, to]
    strategic_to_m: float = 300.0

    # --- erratic drivers
    erratic_fraction: float = 0.10
    erratic_weave_share: float = 0.4  # of erratic drivers: weave only
    erratic_speed_share: float = 0.3  # speed oscillation only; the rest do both
    weave_amplitude_min_m: float = 0.3
    weave_amplitude_max_m: float = 0.9
    weave_amplitude_wide_max_m: float = 0.5  # cap for vehicles wider than 2.2 m
    weave_period_min_s: float = 2.0
    weave_period_max_s: float = 6.0
    speed_amplitude_min_mps: float = 1.0
    speed_amplitude_max_mps: float = 3.0
    speed_period_min_s: float = 3.0
    speed_period_max_s: float = 8.0
    oscillation_jitter: float = 0.35  # relative sd of the frequency's random walk (irregularity)
    oscillation_jitter_time_s: float = 2.0  # correlation time of that random walk

    # --- planted effect (only when planted_effect): target-lane leader or follower erratic
    erratic_extra_gap_m: float = 4.0  # more bumper gap needed at acceptance
    erratic_extra_headway_s: float = 0.3  # ... plus this many seconds at the ego's speed
    erratic_safe_decel_factor: float = 0.7  # the new follower may brake only this fraction
    erratic_time_gap_factor: float = 2.0  # IDM time gap to an erratic target leader, in the move
    erratic_min_gap_extra_m: float = 6.0  # IDM minimum gap added toward it
    # IDM sees the gap s to it as sqrt(s^2 - this), floored softly at 1 m: the unpredictable
    # car looks closer, the form of the paper's phi_pz (c_p z^2); 0 = off
    erratic_gap_shrink_m2: float = 0.0
    erratic_duration_factor: float = 1.25  # the lateral move is slower (capped at the max)
    erratic_keep_time_s: float = 1.5  # an erratic follower closer than this (at the ego's speed)
    erratic_pull_away: float = 0.5  # ... makes the ego accelerate up to this fraction of a_max

    # --- measurement noise on reported positions: AR(1), correlated over noise_time_s
    noise_long_m: float = 0.3
    noise_lat_m: float = 0.12
    noise_time_s: float = 0.3

    # --- file: where and when (NGSIM-like state-plane coordinates and epoch times)
    global_origin_ft: tuple[float, float] = (6451000.0, 1873000.0)
    global_heading_deg: float = 70.0  # direction of travel, counter-clockwise from +Global_X
    start_time_ms: int = 1118847000000  # Global_Time of frame 1 of the first period
    period_spacing_ms: int = 900000  # periods follow one another every 15 minutes

    def __post_init__(self) -> None:
        # A mapping built through OmegaConf gives lists; the field is a pair.
        object.__setattr__(self, "global_origin_ft", tuple(self.global_origin_ft))
        self.validate()

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict that ``build(SyntheticConfig, ...)`` turns back into an equal
        config."""
        out = dataclasses.asdict(self)
        out["global_origin_ft"] = list(self.global_origin_ft)
        return out

    def validate(self) -> None:
        """Raise :class:`ConfigError` for a value the generator cannot work with."""
        for item in dataclasses.fields(self):
            value = getattr(self, item.name)
            if isinstance(value, float) and not math.isfinite(value):
                raise ConfigError(f"data.generator.{item.name} must be finite, got {value!r}")
        positive = (
            "duration_s", "lane_width_m", "recorded_length_m", "warmup_length_m",
            "exit_length_m", "car_length_mean_m", "car_width_mean_m", "truck_width_m",
            "car_desired_speed_mean", "truck_desired_speed_mean", "time_gap_mean_s",
            "max_accel_mean", "truck_max_accel_mean", "comfortable_decel_mean",
            "min_gap_mean_m", "max_decel", "lc_safe_decel", "lc_min_gap_m", "bottleneck_decel",
            "lc_eval_interval_s", "lc_duration_min_s", "weave_period_min_s",
            "speed_period_min_s", "noise_time_s", "oscillation_jitter_time_s", "relax_time_s",
            "erratic_keep_time_s",
        )  # fmt: skip
        for name in positive:
            if not getattr(self, name) > 0:
                raise ConfigError(f"data.generator.{name} must be > 0, got {getattr(self, name)}")
        fractions = (
            "truck_fraction", "strategic_fraction", "erratic_fraction", "erratic_weave_share",
            "erratic_speed_share", "erratic_safe_decel_factor", "lc_relax_min",
        )  # fmt: skip
        for name in fractions:
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(
                    f"data.generator.{name} must be in [0, 1], got {getattr(self, name)}"
                )
        shrink = self.erratic_gap_shrink_m2
        if not shrink >= 0:
            raise ConfigError(f"data.generator.erratic_gap_shrink_m2 must be >= 0, got {shrink}")
        if self.erratic_weave_share + self.erratic_speed_share > 1.0:
            raise ConfigError("data.generator: erratic_weave_share + erratic_speed_share > 1")
        if self.n_lanes < 2:
            raise ConfigError(f"data.generator.n_lanes must be >= 2, got {self.n_lanes}")
        if not 1 <= self.truck_lanes <= self.n_lanes:
            raise ConfigError(
                f"data.generator.truck_lanes must be in [1, n_lanes], got {self.truck_lanes}"
            )
        for lo, hi in (
            ("lc_duration_min_s", "lc_duration_max_s"),
            ("weave_amplitude_min_m", "weave_amplitude_max_m"),
            ("weave_period_min_s", "weave_period_max_s"),
            ("speed_amplitude_min_mps", "speed_amplitude_max_mps"),
            ("speed_period_min_s", "speed_period_max_s"),
            ("truck_length_min_m", "truck_length_max_m"),
            ("strategic_from_m", "strategic_to_m"),
        ):
            if getattr(self, lo) > getattr(self, hi):
                raise ConfigError(f"data.generator.{lo} must be <= {hi}")
        if self.weave_amplitude_max_m >= self.lane_width_m / 2:
            # The centre must stay inside its lane, or weaving would flip Lane_ID.
            raise ConfigError("data.generator.weave_amplitude_max_m must be < lane_width_m / 2")
        if self.preroll_s < 0 or self.noise_long_m < 0 or self.noise_lat_m < 0:
            raise ConfigError("data.generator: preroll_s and the noise levels must be >= 0")
        if not self.periods:
            raise ConfigError("data.generator.periods is empty")
        for name, period in self.periods.items():
            if not period.inflow_veh_h > 0:
                raise ConfigError(f"data.generator.periods.{name}.inflow_veh_h must be > 0")
            speed = period.bottleneck_speed_mps
            if speed is not None and not speed > 0:
                raise ConfigError(f"data.generator.periods.{name}.bottleneck_speed_mps must be > 0")
            if not name or not all(c.isalnum() or c in "_-" for c in name):
                raise ConfigError(
                    f"data.generator.periods: period name {name!r} is not a file-safe word"
                )
