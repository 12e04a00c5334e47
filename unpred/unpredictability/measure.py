"""Unpredictability z of each neighbour at each step of the lane-change scenarios
(docs/method/unpredictability.md).

Notation: N scenarios, M = 4 neighbour slots, K+1 = 71 steps (10 Hz), n = t_n / dt = 2 steps,
s = 2 frames between the predictor's points (5 Hz), Q queries (a neighbour vehicle at the
frame a prediction is made from), U distinct histories encoded.

For neighbour i at step k, with the prediction made from the history ending at k - n:
    z_ik = (1/n) sum_{j=k-n+1..k} | p_ij - phat_ij^(k-n) |
The predictor's points are 0.2 s apart; the offsets at j between two points are linear from
the position at k - n (offset 0) to the first point (``measure: error``, the paper's).
``measure: sigma`` uses the predictor's own uncertainty instead: the predicted standard
deviation sqrt(sigma_x^2 + sigma_y^2) at the same offsets (0 at k - n, linear in between),
averaged the same way. ``mean: most_probable`` (default) takes the likeliest manoeuvre's
Gaussian; ``mixture`` the mixture's mean (and its total standard deviation for ``sigma``).

z_ik = 0 where the scenario masks the neighbour at k, where the neighbour has no full
history at k - n or is not tracked at k - n + 1..k, and (``track_edges: exclude``) where one
of those positions lies within the edge margin of its track's first or last frame; each case
is counted in the report. ``window: trailing`` (the paper's) gives each step its own z;
``window: before_start`` gives each slot the mean per-frame z over the frames ending at the
scenario's start, held over the steps where the neighbour is shown
(:mod:`unpred.unpredictability.queries` decides the queries of both).

Cost: the queries of all scenarios go through the network in batches of ``batch_size``; a
(vehicle, frame) asked by several scenarios is computed once; with
``history_reference: own`` every (vehicle, frame) history in a batch is encoded once and the
encoding reused by every query whose grid contains it (the encoder dominates on a CPU), and the
first social convolution is summed over the occupied cells from each history's tap projections
(``CSLSTM.context_sparse``; a grid holds 3-5 of its 39 cells); only the ceil(n / s) decoder
steps z needs are decoded (1 for t_n = 0.2 s). :func:`compute_z_reference` computes the same z
the plain way (queries planned one at a time, every query on its own, full 25-step decode) for
tests and the benchmark.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
import torch
from torch.nn import functional as nnf

from unpred.data.scenarios import ScenarioBatch
from unpred.data.tracks import DT
from unpred.predictor.cslstm import CSLSTM
from unpred.predictor.lit import LitPredictor
from unpred.predictor.samples import SampleSet, SamplingConfig, TrackIndex
from unpred.unpredictability.queries import (
    QueryFrames,
    QueryPlan,
    before_start_plan,
    plain_plan,
    present_mask,
    trailing_plan,
)
from unpred.utils.devices import resolve_device
from unpred.utils.errors import ConfigError
from unpred.utils.options import build

log = logging.getLogger(__name__)

MEASURES = ("error", "sigma")
MEANS = ("most_probable", "mixture")
TRACK_EDGES = ("exclude", "keep")
WINDOWS = ("trailing", "before_start")
EMA_REACH_WIDTHS = 3.0
"""The smoothing EMA sums over at most 3 widths either side (SPEC 2.2)."""


def _frames_of(seconds: float) -> float:
    return seconds / DT


def _is_frame_multiple(seconds: float, minimum: float) -> bool:
    frames = _frames_of(seconds)
    return math.isfinite(frames) and frames >= minimum and abs(frames - round(frames)) <= 1e-9


@dataclass(frozen=True)
class ZConfig:
    """Options of the unpredictability measure (``predictor.z``).

    - ``t_n_s``: look-back t_n, a positive multiple of dt (0.2 s; 0.5, 1.0, 2.0 s work the same
      way with more decoded points, up to the predictor's 5 s horizon).
    - ``measure``: ``error`` (the paper's) or ``sigma`` (predicted standard deviation);
      ``mean``: ``most_probable`` manoeuvre or the whole ``mixture``.
    - ``track_edges``: ``exclude`` (default) gives z = 0, counted as ``track_edge``, to a query
      whose positions (the history ending at k - n and the observed k - n + 1..k) include a
      frame within ``edge_margin_s`` of its track's first or last frame, where the symmetric
      smoothing window has shrunk and positions are nearly raw (z there is inflated);
      ``keep`` computes them as the paper does.
    - ``edge_margin_s``: that margin, a multiple of dt; None (default) = the smoothing EMA's
      reach, 3 x ``preprocess.smoothing_s`` (1.5 s), which :func:`compute_z` then needs as its
      ``smoothing_s`` argument.
    - ``window``: ``trailing`` (default, the paper's) z at each step from the prediction made
      n steps before it; ``before_start``: one z per neighbour slot, the mean per-frame z over
      the ``before_start_s`` window ending at the scenario's start frame (frames
      start - L + 1 .. start), held over the steps where the neighbour is shown, so that z
      cannot see the manoeuvre it is meant to explain.
    - ``before_start_s``: that window's length L dt, a positive multiple of dt (2.0 s).
    - ``batch_size``, ``device``, ``num_threads``: how it runs (not what it computes).
    """

    t_n_s: float = 0.2  # look-back t_n
    measure: str = "error"  # "error" (paper) or "sigma" (predicted standard deviation)
    mean: str = "most_probable"  # "most_probable" or "mixture"
    track_edges: str = "exclude"  # "exclude" or "keep" (paper: z from nearly raw track ends)
    edge_margin_s: float | None = None  # None: 3 x preprocess.smoothing_s
    window: str = "trailing"  # "trailing" (paper) or "before_start"
    before_start_s: float = 2.0  # length of the before_start window
    batch_size: int = 4096  # queries per network pass
    device: str = "cpu"  # "cpu", "cuda" or "auto"
    num_threads: int | None = None  # torch threads; None leaves the current setting

    def __post_init__(self) -> None:
        if self.measure not in MEASURES:
            raise ConfigError(f"predictor.z.measure={self.measure!r}; expected one of {MEASURES}")
        if self.mean not in MEANS:
            raise ConfigError(f"predictor.z.mean={self.mean!r}; expected one of {MEANS}")
        if not _is_frame_multiple(self.t_n_s, 0.5):
            raise ConfigError(
                f"predictor.z.t_n_s={self.t_n_s}: must be a positive multiple of dt = {DT} s"
            )
        if self.track_edges not in TRACK_EDGES:
            raise ConfigError(
                f"predictor.z.track_edges={self.track_edges!r}; expected one of {TRACK_EDGES}"
            )
        if self.edge_margin_s is not None and not _is_frame_multiple(self.edge_margin_s, 0.0):
            raise ConfigError(
                f"predictor.z.edge_margin_s={self.edge_margin_s}: must be null or a multiple "
                f"of dt = {DT} s, >= 0"
            )
        if self.window not in WINDOWS:
            raise ConfigError(f"predictor.z.window={self.window!r}; expected one of {WINDOWS}")
        if not _is_frame_multiple(self.before_start_s, 0.5):
            raise ConfigError(
                f"predictor.z.before_start_s={self.before_start_s}: must be a positive "
                f"multiple of dt = {DT} s"
            )
        if self.batch_size < 1:
            raise ConfigError(f"predictor.z.batch_size={self.batch_size}: must be >= 1")
        if self.device not in ("cpu", "cuda", "auto") and not self.device.startswith("cuda:"):
            raise ConfigError(f"predictor.z.device={self.device!r}; expected cpu, cuda or auto")

    @property
    def n_steps(self) -> int:
        return round(_frames_of(self.t_n_s))

    @property
    def window_frames(self) -> int | None:
        """L, frames of the before_start window; None for the trailing one."""
        return round(_frames_of(self.before_start_s)) if self.window == "before_start" else None

    def edge_frames(self, smoothing_s: float | None) -> int:
        """E, frames at each end of a track that a query must not use (0 with ``keep``).

        ``smoothing_s`` is the smoothing width T of the tracks (``preprocess.smoothing_s``),
        needed only when ``edge_margin_s`` is None: the margin is then the EMA's reach,
        floor(3 T / dt) frames, the first frame whose window is whole.
        """
        if self.track_edges == "keep":
            return 0
        if self.edge_margin_s is not None:
            return round(_frames_of(self.edge_margin_s))
        if smoothing_s is None:
            raise ConfigError(
                "predictor.z.track_edges='exclude' with predictor.z.edge_margin_s=null needs the "
                "tracks' smoothing width: pass compute_z(..., smoothing_s=preprocess.smoothing_s) "
                "or set predictor.z.edge_margin_s"
            )
        if not math.isfinite(smoothing_s) or smoothing_s < 0:
            raise ConfigError(f"preprocess.smoothing_s={smoothing_s}: must be >= 0 s")
        return math.floor(EMA_REACH_WIDTHS * _frames_of(smoothing_s) + 1e-9)

    def torch_device(self) -> torch.device:
        return resolve_device(self.device, "predictor.z.device")


def _interpolation_weights(n_steps: int, frame_step: int) -> tuple[np.ndarray, int]:
    """Weights ``(n, d + 1)`` from [offset 0, point 1..d] to offsets at 1..n frames, and d."""
    decode_steps = math.ceil(n_steps / frame_step)
    w = np.zeros((n_steps, decode_steps + 1))
    for j in range(1, n_steps + 1):
        lower, frac = divmod(j, frame_step)
        w[j - 1, lower] += 1.0 - frac / frame_step
        if frac:
            w[j - 1, lower + 1] += frac / frame_step
    return w, decode_steps


def _z_values(
    mean: torch.Tensor, sd: torch.Tensor, obs: torch.Tensor, weights: torch.Tensor, measure: str
) -> torch.Tensor:
    """z per query from the decoded points.

    ``mean (Q, d, 2)`` predicted offsets, ``sd (Q, d)`` their scalar standard deviations,
    ``obs (Q, n, 2)`` observed offsets at 1..n frames, ``weights (n, d + 1)`` -> ``(Q,)``.
    """
    if measure == "sigma":
        sd0 = torch.cat((sd.new_zeros(sd.shape[0], 1), sd), dim=1)
        return (sd0 @ weights.T).mean(dim=1)
    mean0 = torch.cat((mean.new_zeros(mean.shape[0], 1, 2), mean), dim=1)
    phat = torch.einsum("jd,qdc->qjc", weights, mean0)
    return torch.linalg.vector_norm(obs - phat, dim=-1).mean(dim=1)


def _decode_likeliest(
    model: CSLSTM, ctx: torch.Tensor, velocity: torch.Tensor, steps: int | None = None
) -> torch.Tensor:
    """Decode the most probable manoeuvre class ``(Q, steps, 5)`` (the only one without)."""
    c = model.config
    if not c.use_maneuvers:
        return model.decode(ctx, velocity, steps=steps)
    lat_logits, lon_logits = model.maneuver_logits(ctx)
    lat = nnf.one_hot(lat_logits.argmax(1), c.num_lat).to(ctx)
    lon = nnf.one_hot(lon_logits.argmax(1), c.num_lon).to(ctx)
    return model.decode(ctx, velocity, lat, lon, steps)


def _gaussian_summary(
    model: CSLSTM, ctx: torch.Tensor, velocity: torch.Tensor, steps: int, mean: str
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean offsets ``(Q, steps, 2)`` and scalar std ``(Q, steps)`` of the chosen Gaussian."""
    if mean == "most_probable" or not model.config.use_maneuvers:
        pred = _decode_likeliest(model, ctx, velocity, steps)
    else:
        pred_all, log_prob = model.decode_all(ctx, velocity, steps)
        w = torch.softmax(log_prob, dim=1)[:, :, None, None]
        mu = (w * pred_all[..., :2]).sum(1)
        second = (w * (pred_all[..., 2:4] ** 2 + pred_all[..., :2] ** 2)).sum(1)
        var = (second - mu**2).clamp(min=0.0).sum(-1)
        return mu, torch.sqrt(var)
    return pred[..., :2], torch.linalg.vector_norm(pred[..., 2:4], dim=-1)


def _observed(index: TrackIndex, rows: np.ndarray, n: int, device: torch.device) -> torch.Tensor:
    """Observed offsets ``(Q, n, 2)`` at 1..n frames after ``rows``."""
    ahead = index.pos[rows[:, None] + np.arange(1, n + 1)[None, :]] - index.pos[rows][:, None]
    return torch.from_numpy(ahead.astype(np.float32)).to(device)


def _shared_batch(
    model: CSLSTM, index: TrackIndex, rows: np.ndarray, sampling: SamplingConfig, device
) -> tuple[torch.Tensor, torch.Tensor, int]:
    """Context ``(Q, 112)`` and target last step ``(Q, 2)`` of unique query ``rows``.

    Returns them and the number of histories encoded.
    """
    ptr, nbr_rows, nbr_cells = index.grid_neighbours(rows, sampling)
    which = np.repeat(np.arange(len(rows)), np.diff(ptr))
    nbr_index = torch.from_numpy(which * model.grid_size + nbr_cells).to(device)
    if sampling.history_reference == "own":
        # A history relative to its own car is the same in every grid: encode each once.
        unique_rows, inverse = np.unique(np.concatenate([rows, nbr_rows]), return_inverse=True)
        hist = index.histories(unique_rows, index.pos[unique_rows], sampling).to(device)
        enc = model.encode(hist)
        inverse = torch.from_numpy(inverse).to(device)
        target = inverse[: len(rows)]
        ctx = model.context_sparse(
            enc[target],
            model.tap_projections(enc),
            inverse[len(rows) :],
            torch.from_numpy(which).to(device),
            torch.from_numpy(nbr_cells).to(device),
        )
        return ctx, CSLSTM.last_step(hist[target]), len(unique_rows)
    hist = index.histories(rows, index.pos[rows], sampling).to(device)
    nbrs = index.histories(nbr_rows, index.pos[rows][which], sampling).to(device)
    ctx = model.context(model.encode(hist), model.encode(nbrs), nbr_index)
    return ctx, CSLSTM.last_step(hist), len(rows) + len(nbr_rows)


@dataclass
class _Setup:
    """What every query of one call shares: the config, the tracks, the network, the decode."""

    cfg: ZConfig
    index: TrackIndex
    net: CSLSTM
    device: torch.device
    sampling: SamplingConfig
    frames: QueryFrames
    weights: torch.Tensor  # (n, d + 1) interpolation weights, float32 on device
    decode_steps: int  # d = ceil(n / s)


def _prepare(
    model: LitPredictor,
    tracks: pd.DataFrame | TrackIndex,
    config: Mapping[str, Any] | ZConfig | None,
    smoothing_s: float | None,
) -> _Setup:
    cfg = build(ZConfig, config, "predictor.z")
    sampling = model.sampling
    n = cfg.n_steps
    weights, decode_steps = _interpolation_weights(n, sampling.frame_step)
    if decode_steps > model.model.config.future_len:
        raise ConfigError(
            f"predictor.z.t_n_s={cfg.t_n_s}: beyond the predictor's {sampling.future_s} s horizon"
        )
    frames = QueryFrames(
        n=n,
        history=sampling.history_frames,
        edge=cfg.edge_frames(smoothing_s),
        window=cfg.window_frames,
    )
    if cfg.num_threads is not None:
        torch.set_num_threads(int(cfg.num_threads))
    index = tracks if isinstance(tracks, TrackIndex) else TrackIndex(tracks)
    device = cfg.torch_device()
    net = model.model.to(device).eval()
    w = torch.from_numpy(weights.astype(np.float32)).to(device)
    return _Setup(cfg, index, net, device, sampling, frames, w, decode_steps)


def _row_z(
    setup: _Setup, rows: np.ndarray, measures: tuple[str, ...]
) -> tuple[dict[str, np.ndarray], int]:
    """z ``(U,)`` per measure of the distinct valid query ``rows (U,)``, from one pass of the
    network, and the histories encoded."""
    index, cfg = setup.index, setup.cfg
    # Queries at the same frame and place share most grid neighbours: batch them together.
    order = np.lexsort((index.pos[rows, 1], index.frame[rows], index.group[rows]))
    z = {measure: np.zeros(len(rows)) for measure in measures}
    encoded = 0
    with torch.inference_mode():
        for start in range(0, len(rows), cfg.batch_size):
            batch = order[start : start + cfg.batch_size]
            ctx, velocity, n_enc = _shared_batch(
                setup.net, index, rows[batch], setup.sampling, setup.device
            )
            encoded += n_enc
            mean, sd = _gaussian_summary(setup.net, ctx, velocity, setup.decode_steps, cfg.mean)
            obs = _observed(index, rows[batch], setup.frames.n, setup.device)
            for measure, values in z.items():
                values[batch] = _z_values(mean, sd, obs, setup.weights, measure).cpu().numpy()
    return z, encoded


def _row_z_plain(setup: _Setup, rows: np.ndarray) -> tuple[np.ndarray, int]:
    """:func:`_row_z` for every query row on its own, built like a training sample."""
    index, cfg, net, sampling = setup.index, setup.cfg, setup.net, setup.sampling
    z = np.zeros(len(rows))
    encoded = 0
    with torch.inference_mode():
        for start in range(0, len(rows), cfg.batch_size):
            batch = rows[start : start + cfg.batch_size]
            ptr, nbr_rows, nbr_cells = index.grid_neighbours(batch, sampling)
            zeros = np.zeros(len(batch), dtype=np.int64)
            fut_len = np.minimum(
                index.rows_ahead(batch) // sampling.frame_step, sampling.future_len
            )
            samples = SampleSet(
                index, sampling, batch, ptr, nbr_rows, nbr_cells, fut_len, zeros, zeros
            )
            sample = samples.collate(np.arange(len(batch))).to(setup.device)
            encoded += len(batch) + len(nbr_rows)
            ctx = net.encode_batch(sample.hist, sample.nbrs, sample.nbr_index)
            velocity = CSLSTM.last_step(sample.hist)
            if cfg.mean == "mixture" and net.config.use_maneuvers:
                pred, log_prob = net.decode_all(ctx, velocity)
                w = torch.softmax(log_prob, dim=1)[:, :, None, None]
                mean = (w * pred[..., :2]).sum(1)
                second = (w * (pred[..., 2:4] ** 2 + pred[..., :2] ** 2)).sum(1)
                sd = torch.sqrt((second - mean**2).clamp(min=0.0).sum(-1))
            else:
                # One full decode of the likeliest class (the mean of the one Gaussian without
                # manoeuvres): the 25 steps, of which z uses the first d.
                pred = _decode_likeliest(net, ctx, velocity)
                mean, sd = pred[..., :2], torch.linalg.vector_norm(pred[..., 2:4], dim=-1)
            mean, sd = mean[:, : setup.decode_steps], sd[:, : setup.decode_steps]
            obs = _observed(index, batch, setup.frames.n, setup.device)
            z[start : start + len(batch)] = (
                _z_values(mean, sd, obs, setup.weights, cfg.measure).cpu().numpy()
            )
    return z, encoded


def _spread(plan: QueryPlan, z_valid: np.ndarray, scenes: ScenarioBatch) -> torch.Tensor:
    """z ``(N, M, K+1)`` float64 from the z of the plan's valid queries ``(Qv,)``.

    Trailing plans target steps; before_start plans target slots, whose mean is held over the
    steps where the neighbour is shown.
    """
    shape = tuple(scenes.neighbour_mask.shape)
    z = torch.zeros(shape, dtype=torch.float64)
    if not plan.per_slot:
        z.view(-1)[torch.from_numpy(plan.target)] = torch.from_numpy(z_valid)
        return z
    slots = shape[0] * shape[1]
    total = np.bincount(plan.target, weights=z_valid, minlength=slots)
    count = np.bincount(plan.target, minlength=slots)
    slot_z = np.divide(total, count, out=np.zeros(slots), where=count > 0)
    held = np.where(present_mask(scenes), slot_z.reshape(shape[0], shape[1], 1), 0.0)
    return torch.from_numpy(held)


def _spread_plain(plan: QueryPlan, z_valid: np.ndarray, scenes: ScenarioBatch) -> torch.Tensor:
    """:func:`_spread` one query at a time."""
    n_sc, m, k1 = scenes.neighbour_mask.shape
    z = np.zeros((n_sc, m, k1))
    if not plan.per_slot:
        for where, value in zip(plan.target.tolist(), z_valid.tolist(), strict=True):
            z.flat[where] = value
        return torch.from_numpy(z)
    by_slot: dict[int, list[float]] = {}
    for slot, value in zip(plan.target.tolist(), z_valid.tolist(), strict=True):
        by_slot.setdefault(slot, []).append(value)
    present = present_mask(scenes)
    for slot, values in by_slot.items():
        i, j = divmod(slot, m)
        z[i, j, present[i, j]] = sum(values) / len(values)
    return torch.from_numpy(z)


def _settings(setup: _Setup, measure: str | None = None) -> dict[str, Any]:
    cfg = setup.cfg
    return {
        "measure": measure or cfg.measure,
        "mean": cfg.mean,
        "window": cfg.window,
        "track_edges": cfg.track_edges,
        "edge_margin_frames": setup.frames.edge,
    }


def compute_z(
    model: LitPredictor,
    tracks: pd.DataFrame | TrackIndex,
    scenes: ScenarioBatch,
    config: Mapping[str, Any] | ZConfig | None = None,
    *,
    smoothing_s: float | None = None,
) -> tuple[torch.Tensor, dict[str, Any]]:
    """z ``(N, M, K+1)`` float64 for ``scenes`` and a report of what was computed.

    ``model`` is a trained :class:`LitPredictor` (moved to ``config.device``); ``tracks`` the
    smoothed tracks table the scenarios were cut from (or its :class:`TrackIndex`);
    ``smoothing_s`` the width T it was smoothed with (``preprocess.smoothing_s``), required by
    ``track_edges: exclude`` unless ``edge_margin_s`` is set (a :class:`ConfigError` otherwise).
    Report: ``queries`` (per-frame z asked: present neighbour-steps for ``trailing``, window
    frames of the slots shown for ``before_start``), ``computed``, ``no_history`` (z = 0: no
    full history at k - n or not tracked until k), ``track_edge`` (z = 0: within the edge
    margin), ``unknown_vehicles`` (slot ids absent from the tracks), ``unique_queries``,
    ``histories_encoded``; for ``before_start`` also ``window_slots`` and ``empty_windows``
    (slots without a valid frame, z = 0); and the settings used (``measure``, ``mean``,
    ``window``, ``track_edges``, ``edge_margin_frames``).
    """
    cfg = build(ZConfig, config, "predictor.z")
    by_measure = compute_z_measures(
        model, tracks, scenes, cfg, (cfg.measure,), smoothing_s=smoothing_s
    )
    return by_measure[cfg.measure]


def compute_z_measures(
    model: LitPredictor,
    tracks: pd.DataFrame | TrackIndex,
    scenes: ScenarioBatch,
    config: Mapping[str, Any] | ZConfig | None,
    measures: tuple[str, ...],
    *,
    smoothing_s: float | None = None,
) -> dict[str, tuple[torch.Tensor, dict[str, Any]]]:
    """:func:`compute_z` for each of ``measures`` (``predictor.z.measure`` values), from one
    query plan and one pass of the network: the measures differ only in what they take from
    the same predictions (the error of the mean, or the predicted spread). Each value is the
    ``(z, report)`` that :func:`compute_z` with that measure returns; ``config.measure`` is
    not used."""
    for measure in measures:
        if measure not in MEASURES:
            raise ConfigError(f"predictor.z.measure={measure!r}; expected one of {MEASURES}")
    setup = _prepare(model, tracks, config, smoothing_s)
    plan_of = trailing_plan if setup.frames.window is None else before_start_plan
    plan = plan_of(setup.index, scenes, setup.frames)
    unique_rows, inverse = np.unique(plan.rows, return_inverse=True)
    z_unique, encoded = _row_z(setup, unique_rows, tuple(dict.fromkeys(measures)))
    out = {}
    for measure, values in z_unique.items():
        z = _spread(plan, values[inverse.reshape(-1)], scenes)
        report = {
            **plan.counts,
            "unique_queries": len(unique_rows),
            "histories_encoded": encoded,
            **_settings(setup, measure),
        }
        out[measure] = (z.to(scenes.z.device), report)
    log.info(
        "z (%s; %s): %d queries, %d computed (%d unique), %d without a full history, %d at a "
        "track edge, %d histories encoded",
        setup.cfg.window,
        ", ".join(out),
        plan.counts["queries"],
        plan.counts["computed"],
        len(unique_rows),
        plan.counts["no_history"],
        plan.counts["track_edge"],
        encoded,
    )
    return out


def compute_z_reference(
    model: LitPredictor,
    tracks: pd.DataFrame | TrackIndex,
    scenes: ScenarioBatch,
    config: Mapping[str, Any] | ZConfig | None = None,
    *,
    smoothing_s: float | None = None,
) -> tuple[torch.Tensor, dict[str, Any]]:
    """The same z computed the plain way, for tests and the benchmark.

    The queries are planned one at a time from the track extents (:func:`plain_plan`); each is
    built like a training sample (:meth:`SampleSet.collate`, so its own target and neighbour
    histories are encoded for it alone), run through the full network with one 25-step decode
    (of every manoeuvre class for ``mean: mixture``), and its first points used; slot means
    and the spreading over steps are plain loops.
    """
    setup = _prepare(model, tracks, config, smoothing_s)
    plan = plain_plan(setup.index, scenes, setup.frames)
    z_valid, encoded = _row_z_plain(setup, plan.rows)
    z = _spread_plain(plan, z_valid, scenes)
    report = {**plan.counts, "histories_encoded": encoded, **_settings(setup)}
    return z.to(scenes.z.device), report
