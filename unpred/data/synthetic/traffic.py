"""Microscopic traffic on a straight multi-lane road: IDM, MOBIL, erratic drivers, one period.

Notation: n vehicles on the road; vehicle i has its centre at (x_i lateral, y_i
longitudinal; docs/method/conventions.md axes), speed v_i and a lane. Lane l (1 = leftmost) spans
x in [(l-1) w, l w]; y = 0 is the start of the recorded section. The loop runs over time
steps only; within a step everything is a numpy operation over all vehicles, which are the
columns of one matrix (rows named below), so that removing and adding vehicles is one
operation each.

Per step (dt = 0.1 s):
1. Lane occupancy. Each vehicle occupies its lane; one that is changing lanes occupies
   both the old and the new lane until its move ends, so followers in both lanes react to
   it and it reacts to leaders in both (this is what keeps merges collision-free).
   One sort of all (lane, y) entries gives every entry its leader.
2. IDM acceleration toward each leader; a vehicle takes the minimum over its entries. The
   free term uses the driver's desired speed, blended into the bottleneck's limit
   downstream of the recording. The time gap is scaled by a relaxation factor (below).
   Speed-erratic drivers add a_osc = A w cos(phi) with a jittered frequency w, which makes
   the speed swing by about +-A, irregularly. A kinematic bound then keeps every bumper
   gap >= 0.5 m even if the leader brakes at the physical limit during the step.
3. MOBIL for drivers due for an evaluation (a Poisson clock, so decisions are not
   synchronised): incentive a'_c - a_c + p (a'_n - a_n + a'_o - a_o) plus a strategic bias
   toward the lane a driver wants once past its decision point; safety: gaps ahead and
   behind >= ``lc_min_gap_m`` and the new follower brakes at most ``lc_safe_decel``.
   Headway relaxation (as in Laval & Leclercq 2008; Schakel et al. 2012): a driver who is
   cut in on, and the lane changer itself, accept a time gap as short as ``lc_relax_min``
   of their own and relax back to it over ``relax_time_s``. Without it no gap in dense
   traffic is ever safe and congested periods would have no lane changes.
   Candidates heading for the same lane within 30 m of each other keep only the front one.
4. Planted effect (``planted_effect``): when the target lane's leader or follower is
   erratic, the gap needed grows by ``erratic_extra_gap_m + erratic_extra_headway_s v``,
   the new follower may brake only ``erratic_safe_decel_factor`` as hard, no short time
   gap is accepted toward the erratic vehicle, the lateral move is slower by
   ``erratic_duration_factor``, and during it the ego follows an erratic target-lane
   leader with ``erratic_time_gap_factor`` times its time gap and
   ``erratic_min_gap_extra_m`` more minimum gap (it falls back, delaying the crossing),
   and pulls away from an erratic target-lane follower that is closer than
   ``erratic_keep_time_s`` at its speed. With ``erratic_gap_shrink_m2`` = C > 0 the IDM also
   sees the gap s to that leader as sqrt(s^2 - C) (floored softly at 1 m): the paper's own
   hypothesis, the shrunk gap of phi_pz, as behaviour.
5. Lateral position: the lane centre, or a quintic from the old to the new centre over the
   manoeuvre's duration U(``lc_duration_min_s``, ``lc_duration_max_s``); weaving drivers
   add A sin(phi), faded out around their own lane changes so that the centre crosses the
   lane line once. Lane_ID is the lane of the centre.
6. Measurement noise: an AR(1) process per vehicle and axis with correlation time
   ``noise_time_s``, added to the reported positions only.

Vehicles enter ``warmup_length_m`` upstream (Poisson arrivals, one FIFO queue per lane, let
in when the gap behind the lane's last vehicle allows) and leave past the exit stretch. The
road starts filled at the period's expected density and runs ``preroll_s`` before recording.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from unpred.data.synthetic.drivers import TRUCK, DriverPool, draw_pool
from unpred.data.synthetic.parameters import PeriodConfig, SyntheticConfig
from unpred.data.tracks import DT

log = logging.getLogger(__name__)

# Rows of the vehicle matrix. Static: pool index, length, IDM v0/T/a/b/s0, politeness,
# erratic flag, weave amplitude/angular frequency, speed amplitude/angular frequency,
# desired lane and where it starts to count.
IDX, LEN, V0, TG, AMAX, BC, S0, POL, ERR, WAMP, WOM, SAMP, SOM, DLANE, DY = range(15)
# Dynamic: position, speed, lane (the old one during a move), move state (on, target lane,
# elapsed, duration, event number), time since the last move, time-gap relaxation factor,
# weave phase/envelope, speed phase, frequency jitters, noise, lateral position, Lane_ID.
Y, V, LANE, LC_ON, LC_TO, LC_T, LC_DUR, LC_EVENT, T_SINCE, TREL = range(15, 25)
WPH, WENV, SPH, WJIT, SJIT, NX, NY, XPOS, LABEL = range(25, 34)
N_ROWS = 34

_KEY = 1.0e5
"""Lane multiplier of the (lane, y) sort key; y + _Y_SHIFT stays well below it."""
_Y_SHIFT = 1.0e4
_HARD_GAP = 0.5
"""Bumper gap (m) the kinematic bound keeps."""
_ENV_TIME = 0.5
"""Time constant (s) of the weave fading out and in around a lane change."""
_EVAL_EVERY = 2
"""Steps between lane-change evaluation rounds (each driver joins one by a Poisson clock)."""
_CONFLICT_M = 30.0
"""Simultaneous candidates for one lane closer than this keep only the front one."""


@dataclass
class PeriodResult:
    """What one period's simulation recorded (vehicles named by their pool index).

    Rows, shape ``(R,)`` each, in recording order (frame-major):
    - idx: int64 pool index; frame: int64, 1 = first recorded frame
    - x, y_front: float64 m, measured lateral centre and front position (noise added)
    - speed, accel: float64 m/s and m/s^2 (true)
    - lane: int64 Lane_ID of the true centre
    - preceding, following: int64 pool index of the same-lane neighbour among recorded
      vehicles, -1 for none; headway: float64 m, front-to-front distance to the preceding
    Lane-change manoeuvres, shape ``(E,)`` each: ev_idx, ev_leader, ev_follower (pool
    indices, -1 for none), ev_start (frame of the first lateral step, may be <= 0),
    ev_duration (s), ev_involved (bool, target leader or follower erratic).
    Lane_ID flips seen in the recording, shape ``(F,)`` each: flip_idx, flip_frame (first
    frame in the new lane), flip_from, flip_to, flip_event (index into the manoeuvres).
    """

    pool: DriverPool
    idx: np.ndarray
    frame: np.ndarray
    x: np.ndarray
    y_front: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    lane: np.ndarray
    preceding: np.ndarray
    following: np.ndarray
    headway: np.ndarray
    ev_idx: np.ndarray
    ev_leader: np.ndarray
    ev_follower: np.ndarray
    ev_start: np.ndarray
    ev_duration: np.ndarray
    ev_involved: np.ndarray
    flip_idx: np.ndarray
    flip_frame: np.ndarray
    flip_from: np.ndarray
    flip_to: np.ndarray
    flip_event: np.ndarray
    n_frames: int


def idm(
    v: np.ndarray,
    v0: np.ndarray,
    time_gap: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    s0: np.ndarray,
    gap: np.ndarray,
    dv: np.ndarray,
) -> np.ndarray:
    """IDM acceleration; every argument is ``(n,)``, ``gap = inf`` for no leader, dv = v - v_lead.

    Above the desired speed (entering the bottleneck) the free term is bounded by -b, so the
    lower limit is approached at a comfortable deceleration instead of a plunge.
    """
    r2 = (v / v0) ** 2
    free = np.maximum(1.0 - r2 * r2, -b / a)
    s_star = s0 + np.maximum(0.0, v * time_gap + v * dv / (2.0 * np.sqrt(a * b)))
    inter = s_star / np.maximum(gap, 0.1)
    return a * (free - inter * inter)


class _Road:
    """Geometry of the road and the bottleneck of one period.

    The bottleneck is a speed limit v_b from ``bottleneck_start_m`` past the recording's end.
    Drivers see it coming: the cap on their speed follows a braking curve at
    ``bottleneck_decel`` down to v_b, and their IDM desired speed blends into 2 v_b over
    ``bottleneck_ramp_m``, so that inside it they drive at v_b with about the IDM
    equilibrium gap of that speed. Its capacity, v_b / (s0 + v_b T + length), is then what
    a queue upstream of it flows at, and that queue moves at about v_b.
    """

    def __init__(self, config: SyntheticConfig, period: PeriodConfig) -> None:
        self.width = config.lane_width_m
        self.n_lanes = config.n_lanes
        self.start = -config.warmup_length_m
        self.end = config.recorded_length_m + config.exit_length_m
        self.recorded = config.recorded_length_m
        self.limit = period.bottleneck_speed_mps
        self.limit_start = config.recorded_length_m + config.bottleneck_start_m
        self.limit_ramp = max(config.bottleneck_ramp_m, 1e-6)
        self.limit_decel = config.bottleneck_decel

    def centre(self, lane: np.ndarray) -> np.ndarray:
        return (lane - 0.5) * self.width

    def desired_speed(self, v0: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``(n,)`` IDM desired speeds at positions ``y``."""
        if self.limit is None:
            return v0
        blend = np.clip((y - self.limit_start) / self.limit_ramp + 1.0, 0.0, 1.0)
        return v0 + blend * (np.minimum(v0, 2.0 * self.limit) - v0)

    def speed_cap(self, y: np.ndarray) -> np.ndarray | float:
        """``(n,)`` highest speed allowed at ``y`` (inf where there is no bottleneck)."""
        if self.limit is None:
            return np.inf
        ahead = np.maximum(self.limit_start - y, 0.0)
        return np.sqrt(self.limit**2 + 2.0 * self.limit_decel * ahead)


class _Arrivals:
    """Poisson arrivals into per-lane FIFO queues at the upstream end; trucks keep right."""

    def __init__(
        self,
        config: SyntheticConfig,
        period: PeriodConfig,
        pool: DriverPool,
        first: int,
        total_s: float,
        rng: np.random.Generator,
    ) -> None:
        count = len(pool) - first
        times = np.cumsum(rng.exponential(3600.0 / period.inflow_veh_h, count))
        first_truck_lane = config.n_lanes - config.truck_lanes + 1
        lanes = np.where(
            pool.v_class[first:] == TRUCK,
            rng.integers(first_truck_lane, config.n_lanes + 1, count),
            rng.integers(1, config.n_lanes + 1, count),
        )
        keep = times <= total_s
        idx = np.arange(first, len(pool))[keep]
        self.times = times[keep]
        self.idx = idx
        # Per lane, the positions (into idx/times) of its arrivals, and how many have entered.
        lane_of = lanes[keep]
        self.queues = [np.flatnonzero(lane_of == lane) for lane in range(1, config.n_lanes + 1)]
        self.heads = np.zeros(config.n_lanes, dtype=np.int64)
        self.next_time = np.array([self._time_at(lane, 0) for lane in range(config.n_lanes)])

    def _time_at(self, lane0: int, head: int) -> float:
        queue = self.queues[lane0]
        return float(self.times[queue[head]]) if head < len(queue) else math.inf

    def waiting(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        """Lanes (1-based) with a vehicle waiting by ``t``, and those vehicles' pool indices."""
        lanes0 = np.flatnonzero(self.next_time <= t)
        first = [self.idx[self.queues[l0][self.heads[l0]]] for l0 in lanes0]
        return lanes0 + 1, np.asarray(first, dtype=np.int64)

    def pop(self, lanes: np.ndarray) -> None:
        """The waiting vehicles of ``lanes`` (1-based) have entered."""
        for lane in lanes:
            l0 = int(lane) - 1
            self.heads[l0] += 1
            self.next_time[l0] = self._time_at(l0, int(self.heads[l0]))


def _angular(period: np.ndarray) -> np.ndarray:
    """2 pi / period, 0 where the period is 0 (no oscillation)."""
    return np.where(period > 0, 2.0 * np.pi / np.maximum(period, 1e-9), 0.0)


def _columns(
    pool: DriverPool, idx: np.ndarray, config: SyntheticConfig, rng: np.random.Generator
) -> np.ndarray:
    """New vehicle-matrix columns ``(N_ROWS, len(idx))``: static fields, random phases, noise."""
    m = len(idx)
    cols = np.zeros((N_ROWS, m))
    cols[IDX] = idx
    cols[LEN] = pool.length[idx]
    cols[V0] = pool.desired_speed[idx]
    cols[TG] = pool.time_gap[idx]
    cols[AMAX] = pool.max_accel[idx]
    cols[BC] = pool.comf_decel[idx]
    cols[S0] = pool.min_gap[idx]
    cols[POL] = pool.politeness[idx]
    cols[ERR] = pool.erratic[idx]
    cols[WAMP] = pool.weave_amplitude[idx]
    cols[WOM] = _angular(pool.weave_period[idx])
    cols[SAMP] = pool.speed_amplitude[idx]
    cols[SOM] = _angular(pool.speed_period[idx])
    cols[DLANE] = pool.desired_lane[idx]
    cols[DY] = pool.decision_y[idx]
    cols[LC_EVENT] = -1
    cols[T_SINCE] = config.lc_cooldown_s
    cols[TREL] = 1.0
    cols[WPH] = rng.uniform(0, 2 * np.pi, m)
    cols[SPH] = rng.uniform(0, 2 * np.pi, m)
    cols[WENV] = 1.0
    cols[NX] = config.noise_lat_m * rng.standard_normal(m)
    cols[NY] = config.noise_long_m * rng.standard_normal(m)
    return cols


def _place(cols: np.ndarray, lane: np.ndarray, y: np.ndarray, v: np.ndarray, road: _Road) -> None:
    cols[LANE] = lane
    cols[LABEL] = lane
    cols[XPOS] = road.centre(cols[LANE])
    cols[Y] = y
    cols[V] = v


def _initial_fill(
    config: SyntheticConfig,
    period: PeriodConfig,
    road: _Road,
    pool: DriverPool,
    rng: np.random.Generator,
) -> tuple[np.ndarray, int]:
    """Fill every lane from the road's end back to its start at the period's expected state.

    The speed is the bottleneck's limit where there is one (the queue behind it), else 90 %
    of each driver's desired speed; the spacing is the larger of the IDM equilibrium spacing
    and the one the inflow gives at that speed. Returns the columns and the first pool index
    left for the arrivals.
    """
    lane_flow = period.inflow_veh_h / 3600.0 / config.n_lanes
    first_truck_lane = config.n_lanes - config.truck_lanes + 1
    taken, lanes, ys, vs = [], [], [], []
    nxt = 0
    for lane in range(1, config.n_lanes + 1):
        y = road.end - 1.0
        while True:
            # As at the entrance, trucks only in the right lanes: skip them elsewhere.
            while pool.v_class[nxt] == TRUCK and lane < first_truck_lane:
                nxt += 1
            i = nxt
            v0 = float(pool.desired_speed[i])
            v = 0.9 * v0 if road.limit is None else min(road.limit, 0.9 * v0)
            eq_gap = (pool.min_gap[i] + v * pool.time_gap[i]) / math.sqrt(1 - (v / v0) ** 4)
            y -= max(eq_gap + pool.length[i], v / lane_flow)
            if y - pool.length[i] / 2 < road.start:
                break
            taken.append(i)
            lanes.append(lane)
            ys.append(y)
            vs.append(v)
            nxt += 1
    order = np.argsort(taken)
    cols = _columns(pool, np.asarray(taken, dtype=np.int64)[order], config, rng)
    _place(
        cols,
        np.asarray(lanes, dtype=float)[order],
        np.asarray(ys)[order],
        np.asarray(vs)[order],
        road,
    )
    return cols, nxt


@dataclass
class _Entries:
    """Lane occupancy sorted by (lane, y): ``(m,)`` arrays, m >= n (changers count twice).

    veh: vehicle column; lane; key (the sort key); leader: column of the entry's leader
    (itself where has_leader is False); rank: ``(n,)`` sorted position of each vehicle's
    entry in its own (old) lane; changing: ``(m - n,)`` columns of the vehicles in a move,
    whose entries in the target lane sit at ``rank_target``.
    """

    veh: np.ndarray
    lane: np.ndarray
    key: np.ndarray
    has_leader: np.ndarray
    leader: np.ndarray
    rank: np.ndarray
    changing: np.ndarray
    rank_target: np.ndarray

    def per_vehicle_min(self, values: np.ndarray) -> np.ndarray:
        """``(n,)`` minimum over each vehicle's entries of the per-entry ``values`` ``(m,)``."""
        out = values[self.rank]
        out[self.changing] = np.minimum(out[self.changing], values[self.rank_target])
        return out

    def neighbours(self, lane: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, ...]:
        """Leader and follower entries in ``lane`` around position ``y`` (``(k,)`` each).

        Returns (leader entry, has leader, follower entry, has follower); entries are
        positions in the sorted arrays, clipped into range where there is none.
        """
        m = len(self.veh)
        pos = np.searchsorted(self.key, lane * _KEY + y + _Y_SHIFT)
        lead_e = np.minimum(pos, m - 1)
        fol_e = np.maximum(pos - 1, 0)
        has_lead = (pos < m) & (self.lane[lead_e] == lane)
        has_fol = (pos > 0) & (self.lane[fol_e] == lane)
        return lead_e, has_lead, fol_e, has_fol

    def last_in_lanes(self, lanes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Column of the most upstream vehicle in each of ``lanes`` ``(k,)``, and whether any."""
        pos = np.minimum(np.searchsorted(self.lane, lanes), len(self.veh) - 1)
        return self.veh[pos], self.lane[pos] == lanes


class _Simulation:
    """One period's state and its step function; the model is in the module docstring."""

    def __init__(self, config: SyntheticConfig, period: PeriodConfig, rng: np.random.Generator):
        self.c = config
        self.road = _Road(config, period)
        self.rng = rng
        self.preroll = int(round(config.preroll_s / DT))
        self.n_steps = self.preroll + int(round(config.duration_s / DT))
        total_s = self.n_steps * DT
        # Enough drivers for the road at jam density plus every arrival.
        fill = int(config.n_lanes * (self.road.end - self.road.start) / 5.0) + 10
        arrivals = int(period.inflow_veh_h / 3600.0 * total_s * 1.3 + 50)
        self.pool = draw_pool(config, rng, fill + arrivals)
        self.A, first = _initial_fill(config, period, self.road, self.pool, rng)
        self.arrivals = _Arrivals(config, period, self.pool, first, total_s, rng)
        self.noise_rho = math.exp(-DT / config.noise_time_s)
        self.jitter_rho = math.exp(-DT / config.oscillation_jitter_time_s)
        self.relax = DT / config.relax_time_s
        self.n_events = 0
        self.events: list[tuple[np.ndarray, ...]] = []
        self.rows: list[tuple[np.ndarray, ...]] = []
        self.flips: list[tuple[np.ndarray, ...]] = []
        self.accel = np.zeros(0)
        self.prev_label = np.zeros(0)
        self.prev_front = np.zeros(0)

    def _idm_of(self, cols, gap, v_lead, v0, trel) -> np.ndarray:
        """IDM acceleration of vehicle columns ``cols`` ``(k,)`` with time-gap factor ``trel``."""
        A = self.A
        v = A[V, cols]
        time_gap = A[TG, cols] * trel
        return idm(v, v0[cols], time_gap, A[AMAX, cols], A[BC, cols], A[S0, cols], gap, v - v_lead)

    def _gap(self, ahead: np.ndarray, behind: np.ndarray, exists: np.ndarray) -> np.ndarray:
        """Bumper gap from vehicle ``behind`` to ``ahead`` (columns); inf where not ``exists``."""
        A = self.A
        gap = A[Y, ahead] - A[Y, behind] - 0.5 * (A[LEN, ahead] + A[LEN, behind])
        return np.where(exists, gap, np.inf)

    # ---------------------------------------------------------------- occupancy and IDM
    def _entries(self) -> _Entries:
        A = self.A
        n = A.shape[1]
        changing = np.flatnonzero(A[LC_ON] > 0)
        veh = np.concatenate([np.arange(n), changing])
        lane = np.concatenate([A[LANE], A[LC_TO, changing]])
        key = lane * _KEY + (A[Y, veh] + _Y_SHIFT)
        order = np.argsort(key, kind="stable")
        rank = np.empty(len(veh), dtype=np.int64)
        rank[order] = np.arange(len(veh))
        veh, lane = veh[order], lane[order]
        has_leader = np.zeros(len(veh), dtype=bool)
        has_leader[:-1] = lane[1:] == lane[:-1]
        leader = veh.copy()
        leader[:-1] = np.where(has_leader[:-1], veh[1:], veh[:-1])
        return _Entries(veh, lane, key[order], has_leader, leader, rank[:n], changing, rank[n:])

    def _entry_accel(self, e: _Entries, v0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """IDM acceleration and kinematic speed bound per sorted entry, ``(m,)`` each."""
        A, c = self.A, self.c
        veh, leader = e.veh, e.leader
        gap = self._gap(leader, veh, e.has_leader)
        trel = A[TREL, veh]
        s0 = A[S0, veh]
        if c.planted_effect:
            # In the target lane of a manoeuvre an erratic leader is given more room.
            wary = e.has_leader & (A[ERR, leader] > 0) & (A[LC_ON, veh] > 0)
            wary &= A[LC_TO, veh] == e.lane
            trel = np.where(wary, c.erratic_time_gap_factor, trel)
            s0 = np.where(wary, s0 + c.erratic_min_gap_extra_m, s0)
        seen = gap
        if c.planted_effect and c.erratic_gap_shrink_m2 > 0:
            # softplus of width 1 m^2, as the features' floor: never closer than touching
            shrunk = np.logaddexp(0.0, np.where(wary, gap, 0.0) ** 2 - c.erratic_gap_shrink_m2)
            seen = np.where(wary, np.sqrt(np.maximum(shrunk, 1.0)), gap)
        v, vl = A[V, veh], A[V, leader]
        acc = idm(v, v0[veh], A[TG, veh] * trel, A[AMAX, veh], A[BC, veh], s0, seen, v - vl)
        lead_step = 0.5 * (vl + np.maximum(0.0, vl - c.max_decel * DT)) * DT
        vmax = np.where(e.has_leader, 2.0 * (gap - _HARD_GAP + lead_step) / DT - v, np.inf)
        return acc, vmax

    # ---------------------------------------------------------------- MOBIL
    def _candidates(self) -> np.ndarray:
        """Columns of the drivers who evaluate a lane change this step."""
        A, c = self.A, self.c
        y = A[Y]
        due = (
            (A[LC_ON] == 0)
            & (A[T_SINCE] >= c.lc_cooldown_s)
            & (self.rng.random(A.shape[1]) < _EVAL_EVERY * DT / c.lc_eval_interval_s)
            & (y > self.road.start + 50.0)
            & (y < self.road.end - 100.0)
        )
        return np.flatnonzero(due)

    def _relaxed(self, gap: np.ndarray, cols: np.ndarray, exists: np.ndarray) -> np.ndarray:
        """Time-gap factor that makes ``gap`` acceptable to ``cols``, in [lc_relax_min, 1]."""
        A = self.A
        want = A[V, cols] * A[TG, cols]
        factor = (gap - A[S0, cols]) / np.maximum(want, 1e-6)
        return np.where(exists, np.clip(factor, self.c.lc_relax_min, 1.0), 1.0)

    def _lane_changes(self, e: _Entries, acc_e: np.ndarray, a_own: np.ndarray, v0, step: int):
        """Start the lane changes that MOBIL accepts this step (modifies the vehicle matrix)."""
        A, c = self.A, self.c
        due = self._candidates()
        if due.size == 0:
            return
        k = due.size
        cand = np.concatenate([due, due])  # first half looks left, second half right
        direction = np.concatenate([-np.ones(k), np.ones(k)])
        own = A[LANE, cand]
        target = own + direction
        yc, vc = A[Y, cand], A[V, cand]

        lead_e, has_lead, fol_e, has_fol = e.neighbours(target, yc)
        lead, fol = e.veh[lead_e], e.veh[fol_e]
        involved = (has_lead & (A[ERR, lead] > 0)) | (has_fol & (A[ERR, fol] > 0))
        wary = involved & c.planted_effect
        gap_lead = self._gap(lead, cand, has_lead)
        gap_fol = self._gap(cand, fol, has_fol)
        # Short time gaps are tolerated for a while, except toward an erratic vehicle.
        rel_ego = np.where(wary, 1.0, self._relaxed(gap_lead, cand, has_lead))
        rel_fol = np.where(wary, 1.0, self._relaxed(gap_fol, fol, has_fol))
        a_new = self._idm_of(cand, gap_lead, A[V, lead], v0, rel_ego)
        a_fol_new = np.where(has_fol, self._idm_of(fol, gap_fol, vc, v0, rel_fol), 0.0)
        a_fol_old = np.where(has_fol, acc_e[fol_e], 0.0)

        # The old follower gets the ego's old leader once the ego has left.
        r = e.rank[cand]
        m = len(e.veh)
        ofol_e, olead_e = np.maximum(r - 1, 0), np.minimum(r + 1, m - 1)
        has_ofol = (r > 0) & (e.lane[ofol_e] == own)
        has_olead = (r < m - 1) & (e.lane[olead_e] == own)
        ofol, olead = e.veh[ofol_e], e.veh[olead_e]
        gap_o = self._gap(olead, ofol, has_olead)
        a_ofol_new = np.where(
            has_ofol, self._idm_of(ofol, gap_o, A[V, olead], v0, A[TREL, ofol]), 0.0
        )
        a_ofol_old = np.where(has_ofol, acc_e[ofol_e], 0.0)

        incentive = a_new - a_own[cand]
        incentive += A[POL, cand] * (a_fol_new - a_fol_old + a_ofol_new - a_ofol_old)
        goal = A[DLANE, cand]
        goal_on = (goal > 0) & (yc >= A[DY, cand])
        toward = np.sign(goal - own) == direction
        incentive += np.where(goal_on, np.where(toward, c.strategic_bias, -c.strategic_bias), 0.0)

        min_gap = c.lc_min_gap_m + np.where(
            wary, c.erratic_extra_gap_m + c.erratic_extra_headway_s * vc, 0.0
        )
        safe_decel = c.lc_safe_decel * np.where(wary, c.erratic_safe_decel_factor, 1.0)
        safe = (
            (target >= 1)
            & (target <= c.n_lanes)
            & (gap_lead >= min_gap)
            & (gap_fol >= min_gap)
            & (a_fol_new >= -safe_decel)
            & (a_new >= -c.lc_safe_decel)
        )
        score = np.where(safe, incentive - c.lc_threshold, -np.inf)
        pick = np.where(score[k:] > score[:k], np.arange(k, 2 * k), np.arange(k))
        pick = pick[score[pick] > 0]
        if pick.size == 0:
            return
        pick = _without_conflicts(pick, target, yc)
        ego = cand[pick]
        A[TREL, ego] = np.minimum(A[TREL, ego], rel_ego[pick])
        cut_in = fol[pick][has_fol[pick]]
        A[TREL, cut_in] = np.minimum(A[TREL, cut_in], rel_fol[pick][has_fol[pick]])
        self._start(
            ego,
            target[pick],
            involved[pick],
            np.where(has_lead, A[IDX, lead], -1)[pick],
            np.where(has_fol, A[IDX, fol], -1)[pick],
            step,
        )

    def _start(self, cols, target, involved, leader, follower, step: int) -> None:
        A, c = self.A, self.c
        duration = self.rng.uniform(c.lc_duration_min_s, c.lc_duration_max_s, cols.size)
        if c.planted_effect:
            slower = np.minimum(duration * c.erratic_duration_factor, c.lc_duration_max_s)
            duration = np.where(involved, slower, duration)
        # Whole frames, so the move ends exactly where the ground-truth file says.
        shortest = np.ceil(c.lc_duration_min_s / DT - 1e-9)
        longest = np.floor(c.lc_duration_max_s / DT + 1e-9)
        frames = np.clip(np.round(duration / DT), shortest, longest)
        duration = frames * DT
        A[LC_ON, cols] = 1.0
        A[LC_TO, cols] = target
        A[LC_T, cols] = 0.0
        A[LC_DUR, cols] = duration
        A[LC_EVENT, cols] = self.n_events + np.arange(cols.size)
        self.n_events += cols.size
        first_frame = np.full(cols.size, step - self.preroll + 1)
        self.events.append((A[IDX, cols], leader, follower, first_frame, duration, involved.copy()))

    # ---------------------------------------------------------------- one step
    def step(self, step: int) -> _Entries:
        """Advance one dt; returns the lane occupancy the step was computed from."""
        A, c, road = self.A, self.c, self.road
        n = A.shape[1]
        entries = self._entries()
        v0 = road.desired_speed(A[V0], A[Y])
        acc_e, vmax_e = self._entry_accel(entries, v0)
        a_idm = entries.per_vehicle_min(acc_e)
        vmax = entries.per_vehicle_min(vmax_e)
        if step % _EVAL_EVERY == 0:
            self._lane_changes(entries, acc_e, a_idm, v0, step)

        noise = self.rng.standard_normal((4, n))
        jitter = c.oscillation_jitter * math.sqrt(1 - self.jitter_rho**2)
        A[WJIT] = self.jitter_rho * A[WJIT] + jitter * noise[0]
        A[SJIT] = self.jitter_rho * A[SJIT] + jitter * noise[1]
        s_om = A[SOM] * np.maximum(1.0 + A[SJIT], 0.2)
        a = a_idm + A[SAMP] * s_om * np.cos(A[SPH])
        if c.planted_effect:
            a += self._pull_away(entries)
        a = np.maximum(a, -c.max_decel)
        v_old = A[V].copy()
        self.prev_front = A[Y] + 0.5 * A[LEN]
        vmax = np.minimum(vmax, road.speed_cap(A[Y]))
        v_new = np.clip(v_old + a * DT, 0.0, np.maximum(vmax, 0.0))
        A[Y] += 0.5 * (v_old + v_new) * DT
        A[V] = v_new
        A[SPH] += s_om * DT
        A[TREL] += (1.0 - A[TREL]) * self.relax
        self.accel = (v_new - v_old) / DT

        self._lateral()
        scale = math.sqrt(1 - self.noise_rho**2)
        A[NX] = self.noise_rho * A[NX] + scale * c.noise_lat_m * noise[2]
        A[NY] = self.noise_rho * A[NY] + scale * c.noise_long_m * noise[3]
        return entries

    def _pull_away(self, e: _Entries) -> np.ndarray:
        """``(n,)`` extra acceleration of lane changers closely followed by an erratic vehicle.

        Planted effect: during the move the ego gains distance on an erratic target-lane
        follower closer than ``erratic_keep_time_s`` at its speed, by up to
        ``erratic_pull_away`` of its maximum acceleration (its IDM toward the leaders still
        brakes it, and the kinematic bound keeps the gap ahead).
        """
        A, c = self.A, self.c
        push = np.zeros(A.shape[1])
        ego = e.changing
        if ego.size == 0:
            return push
        fe = np.maximum(e.rank_target - 1, 0)
        has = (e.rank_target > 0) & (e.lane[fe] == e.lane[e.rank_target])
        fol = e.veh[fe]
        wary = has & (A[ERR, fol] > 0)
        if not wary.any():
            return push
        gap = self._gap(ego, fol, has)
        keep = A[S0, ego] + c.erratic_keep_time_s * A[V, ego]
        closeness = np.clip(1.0 - gap / np.maximum(keep, 1e-6), 0.0, 1.0)
        push[ego] = np.where(wary, c.erratic_pull_away * A[AMAX, ego] * closeness, 0.0)
        return push

    def _lateral(self) -> None:
        """Advance the manoeuvres and the weave; update XPOS and LABEL."""
        A, road = self.A, self.road
        on = A[LC_ON] > 0
        A[LC_T] += np.where(on, DT, 0.0)
        done = on & (A[LC_T] >= A[LC_DUR] - 1e-9)
        A[LANE] = np.where(done, A[LC_TO], A[LANE])
        A[T_SINCE] = np.where(on, 0.0, A[T_SINCE] + DT)
        on &= ~done
        A[LC_ON] = on
        tau = np.clip(A[LC_T] / np.maximum(A[LC_DUR], 1e-9), 0.0, 1.0)
        shape = tau * tau * tau * (10.0 + tau * (-15.0 + 6.0 * tau))
        base = road.centre(A[LANE]) + np.where(on, (A[LC_TO] - A[LANE]) * road.width * shape, 0.0)
        A[WENV] += (np.where(on, 0.0, 1.0) - A[WENV]) * (DT / _ENV_TIME)
        A[WPH] += A[WOM] * np.maximum(1.0 + A[WJIT], 0.2) * DT
        A[XPOS] = base + A[WENV] * A[WAMP] * np.sin(A[WPH])
        self.prev_label = A[LABEL].copy()
        A[LABEL] = np.clip(np.floor(A[XPOS] / road.width) + 1.0, 1, road.n_lanes)

    # ---------------------------------------------------------------- recording
    def record(self, step: int) -> None:
        """Keep the rows of the vehicles whose front is in the recorded section."""
        A = self.A
        frame = step - self.preroll + 1
        front = A[Y] + 0.5 * A[LEN]
        rec = np.flatnonzero((front >= 0.0) & (front <= self.road.recorded))
        if rec.size == 0:
            return
        order = np.argsort(A[LABEL, rec] * _KEY + front[rec] + _Y_SHIFT, kind="stable")
        cols = rec[order]
        lab = A[LABEL, cols].astype(np.int64)
        f = front[cols]
        same = lab[1:] == lab[:-1]
        idx = A[IDX, cols].astype(np.int64)
        preceding = np.full(cols.size, -1, dtype=np.int64)
        following = np.full(cols.size, -1, dtype=np.int64)
        headway = np.zeros(cols.size)
        preceding[:-1] = np.where(same, idx[1:], -1)
        following[1:] = np.where(same, idx[:-1], -1)
        headway[:-1] = np.where(same, f[1:] - f[:-1], 0.0)
        frames = np.full(cols.size, frame, dtype=np.int64)
        x_meas = A[XPOS, cols] + A[NX, cols]
        y_meas = f + A[NY, cols]
        self.rows.append(
            (idx, frames, x_meas, y_meas, A[V, cols], self.accel[cols], lab)
            + (preceding, following, headway)
        )
        # A flip counts only where the file shows both sides of it.
        flipped = (self.prev_label[cols] != lab) & (self.prev_front[cols] >= 0.0)
        if flipped.any() and frame > 1:
            fc = cols[flipped]
            self.flips.append(
                (idx[flipped], frames[flipped], self.prev_label[fc].astype(np.int64))
                + (lab[flipped], A[LC_EVENT, fc].astype(np.int64))
            )

    # ---------------------------------------------------------------- boundaries
    def boundaries(self, entries: _Entries, t: float) -> None:
        """Let the first waiting vehicle of each lane in where there is room; drop finishers.

        ``entries`` is this step's occupancy: the most upstream vehicle of a lane is still
        the same one after the step (vehicles entering at the same time go in other lanes).
        """
        road, pool, c = self.road, self.pool, self.c
        A = self.A
        lanes, waiting = self.arrivals.waiting(t)
        new = None
        if lanes.size:
            y_new = road.start + 0.5 * pool.length[waiting]
            v_in = pool.desired_speed[waiting]
            last, any_in_lane = entries.last_in_lanes(lanes.astype(float))
            gap = np.where(
                any_in_lane,
                A[Y, last] - 0.5 * A[LEN, last] - y_new - 0.5 * pool.length[waiting],
                np.inf,
            )
            # Behind a vehicle close ahead, enter no faster than it.
            v_in = np.where(gap < 150.0, np.minimum(v_in, A[V, last]), v_in)
            room = gap >= pool.min_gap[waiting] + pool.time_gap[waiting] * v_in
            if room.any():
                new = _columns(pool, waiting[room], c, self.rng)
                _place(new, lanes[room].astype(float), y_new[room], v_in[room], road)
                self.arrivals.pop(lanes[room])
        keep = A[Y] - 0.5 * A[LEN] <= road.end
        A = A if keep.all() else A[:, keep]
        self.A = A if new is None else np.concatenate([A, new], axis=1)

    def run(self) -> PeriodResult:
        for step in range(self.n_steps):
            entries = self.step(step)
            if step >= self.preroll:
                self.record(step)
            self.boundaries(entries, (step + 1) * DT)
        return self._result()

    def _result(self) -> PeriodResult:
        def cat(chunks: list[tuple[np.ndarray, ...]], i: int, dtype: type) -> np.ndarray:
            if not chunks:
                return np.zeros(0, dtype)
            return np.concatenate([chunk[i] for chunk in chunks]).astype(dtype)

        rows, ev, fl = self.rows, self.events, self.flips
        i64, f64 = np.int64, np.float64
        return PeriodResult(
            pool=self.pool,
            idx=cat(rows, 0, i64),
            frame=cat(rows, 1, i64),
            x=cat(rows, 2, f64),
            y_front=cat(rows, 3, f64),
            speed=cat(rows, 4, f64),
            accel=cat(rows, 5, f64),
            lane=cat(rows, 6, i64),
            preceding=cat(rows, 7, i64),
            following=cat(rows, 8, i64),
            headway=cat(rows, 9, f64),
            ev_idx=cat(ev, 0, i64),
            ev_leader=cat(ev, 1, i64),
            ev_follower=cat(ev, 2, i64),
            ev_start=cat(ev, 3, i64),
            ev_duration=cat(ev, 4, f64),
            ev_involved=cat(ev, 5, bool),
            flip_idx=cat(fl, 0, i64),
            flip_frame=cat(fl, 1, i64),
            flip_from=cat(fl, 2, i64),
            flip_to=cat(fl, 3, i64),
            flip_event=cat(fl, 4, i64),
            n_frames=self.n_steps - self.preroll,
        )


def _without_conflicts(pick: np.ndarray, target: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Of candidates ``pick`` heading for one lane within _CONFLICT_M, keep the front one."""
    p = pick[np.lexsort((y[pick], target[pick]))]
    clash = np.zeros(p.size, dtype=bool)
    clash[:-1] = (target[p[1:]] == target[p[:-1]]) & (y[p[1:]] - y[p[:-1]] < _CONFLICT_M)
    return np.sort(p[~clash])


def simulate_period(
    config: SyntheticConfig, period: PeriodConfig, rng: np.random.Generator
) -> PeriodResult:
    """Run one period (``preroll_s`` then ``duration_s`` recorded) and return the recording."""
    result = _Simulation(config, period, rng).run()
    log.info(
        "simulated %d frames: %d rows, %d manoeuvres, %d lane flips recorded",
        result.n_frames,
        len(result.idx),
        len(result.ev_idx),
        len(result.flip_idx),
    )
    return result
