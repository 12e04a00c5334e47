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

z_ik = 0 where the scenario masks the neighbour at k, and where the neighbour has no full
history at k - n or is not tracked at k - n + 1..k; both cases are counted in the report.

Cost: the queries of all scenarios go through the network in batches of ``batch_size``; a
(vehicle, frame) asked by several scenarios is computed once; with
``history_reference: own`` every (vehicle, frame) history in a batch is encoded once and the
encoding reused by every query whose grid contains it (the encoder dominates on a CPU), and the
first social convolution is summed over the occupied cells from each history's tap projections
(``CSLSTM.context_sparse``; a grid holds 3-5 of its 39 cells); only the ceil(n / s) = 1
decoder steps z needs are decoded. :func:`compute_z_reference` computes
the same z the plain way (every query on its own, full 25-step decode) for tests and the
benchmark.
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
from unpred.utils.devices import resolve_device
from unpred.utils.errors import ConfigError
from unpred.utils.options import build

log = logging.getLogger(__name__)

MEASURES = ("error", "sigma")
MEANS = ("most_probable", "mixture")


@dataclass(frozen=True)
class ZConfig:
    """Options of the unpredictability measure (``predictor.z``)."""

    t_n_s: float = 0.2  # look-back t_n
    measure: str = "error"  # "error" (paper) or "sigma" (predicted standard deviation)
    mean: str = "most_probable"  # "most_probable" or "mixture"
    batch_size: int = 4096  # queries per network pass
    device: str = "cpu"  # "cpu", "cuda" or "auto"
    num_threads: int | None = None  # torch threads; None leaves the current setting

    def __post_init__(self) -> None:
        if self.measure not in MEASURES:
            raise ConfigError(f"predictor.z.measure={self.measure!r}; expected one of {MEASURES}")
        if self.mean not in MEANS:
            raise ConfigError(f"predictor.z.mean={self.mean!r}; expected one of {MEANS}")
        steps = self.t_n_s / DT
        if steps < 0.5 or abs(steps - round(steps)) > 1e-9:
            raise ConfigError(
                f"predictor.z.t_n_s={self.t_n_s}: must be a positive multiple of dt = {DT} s"
            )
        if self.batch_size < 1:
            raise ConfigError(f"predictor.z.batch_size={self.batch_size}: must be >= 1")
        if self.device not in ("cpu", "cuda", "auto") and not self.device.startswith("cuda:"):
            raise ConfigError(f"predictor.z.device={self.device!r}; expected cpu, cuda or auto")

    @property
    def n_steps(self) -> int:
        return round(self.t_n_s / DT)

    def torch_device(self) -> torch.device:
        return resolve_device(self.device, "predictor.z.device")


@dataclass
class _Queries:
    """The valid queries: positions in the flat (N*M*K1) z and the rows they predict from."""

    flat: np.ndarray  # (Qv,) positions in z.view(-1)
    rows: np.ndarray  # (Qv,) track rows at k - n
    counts: dict[str, int]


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


def _queries(
    index: TrackIndex, scenes: ScenarioBatch, sampling: SamplingConfig, n: int
) -> _Queries:
    ids = scenes.neighbour_ids.cpu().numpy()  # (N, M)
    n_sc, m = ids.shape
    k1 = scenes.horizon + 1
    datasets = np.repeat(np.asarray(scenes.dataset, dtype=object), m)
    periods = np.repeat(np.asarray(scenes.period, dtype=object), m)
    vkeys = index.vehicle_keys(list(datasets), list(periods), ids.reshape(-1)).reshape(n_sc, m)
    vkeys = np.where(ids >= 0, vkeys, -1)
    present = scenes.neighbour_mask.cpu().numpy() & (ids >= 0)[:, :, None]  # (N, M, K1)
    frames = scenes.start_frame.cpu().numpy()[:, None, None] + np.arange(k1)[None, None, :] - n
    rows = index.rows_at(
        np.broadcast_to(vkeys[:, :, None], present.shape).reshape(-1),
        frames.repeat(m, 1).reshape(-1),
    )
    present = present.reshape(-1)
    safe = np.maximum(rows, 0)
    full = (rows >= 0) & (index.rows_back(safe) >= sampling.history_frames)
    full &= index.rows_ahead(safe) >= n
    valid = present & full
    unknown = int(((vkeys < 0) & (ids >= 0)).sum())
    counts = {
        "queries": int(present.sum()),
        "computed": int(valid.sum()),
        "no_history": int((present & ~full).sum()),
        "unknown_vehicles": unknown,
    }
    flat = np.flatnonzero(valid)
    return _Queries(flat=flat, rows=rows[flat], counts=counts)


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


def _prepare(
    model: LitPredictor, tracks: pd.DataFrame | TrackIndex, config: Mapping[str, Any] | ZConfig
) -> tuple[ZConfig, TrackIndex, CSLSTM, torch.device]:
    cfg = build(ZConfig, config, "predictor.z")
    if cfg.num_threads is not None:
        torch.set_num_threads(int(cfg.num_threads))
    index = tracks if isinstance(tracks, TrackIndex) else TrackIndex(tracks)
    device = cfg.torch_device()
    net = model.model.to(device).eval()
    return cfg, index, net, device


def compute_z(
    model: LitPredictor,
    tracks: pd.DataFrame | TrackIndex,
    scenes: ScenarioBatch,
    config: Mapping[str, Any] | ZConfig | None = None,
) -> tuple[torch.Tensor, dict[str, Any]]:
    """z ``(N, M, K+1)`` float64 for ``scenes`` and a report of what was computed.

    ``model`` is a trained :class:`LitPredictor` (moved to ``config.device``); ``tracks`` the
    smoothed tracks table the scenarios were cut from (or its :class:`TrackIndex`). Report:
    ``queries`` (neighbour present), ``computed``, ``no_history`` (z = 0: no full history at
    k - n), ``unknown_vehicles`` (slot ids absent from the tracks), ``unique_queries``,
    ``histories_encoded``, and the ``measure`` / ``mean`` used.
    """
    cfg, index, net, device = _prepare(model, tracks, config)
    sampling = model.sampling
    n = cfg.n_steps
    q = _queries(index, scenes, sampling, n)
    weights_np, steps = _interpolation_weights(n, sampling.frame_step)
    weights = torch.from_numpy(weights_np.astype(np.float32)).to(device)
    unique_rows, inverse = np.unique(q.rows, return_inverse=True)
    # Queries at the same frame and place share most grid neighbours: batch them together.
    order = np.lexsort(
        (index.pos[unique_rows, 1], index.frame[unique_rows], index.group[unique_rows])
    )
    unique_rows = unique_rows[order]
    position = np.empty_like(order)
    position[order] = np.arange(len(order))
    z_unique = np.zeros(len(unique_rows))
    encoded = 0
    with torch.inference_mode():
        for start in range(0, len(unique_rows), cfg.batch_size):
            rows = unique_rows[start : start + cfg.batch_size]
            ctx, velocity, n_enc = _shared_batch(net, index, rows, sampling, device)
            encoded += n_enc
            mean, sd = _gaussian_summary(net, ctx, velocity, steps, cfg.mean)
            obs = _observed(index, rows, n, device)
            z_unique[start : start + len(rows)] = _z_values(
                mean, sd, obs, weights, cfg.measure
            ).cpu()
    z = torch.zeros(scenes.neighbour_mask.shape, dtype=torch.float64)
    z.view(-1)[torch.from_numpy(q.flat)] = torch.from_numpy(z_unique[position[inverse]])
    report = {
        **q.counts,
        "unique_queries": len(unique_rows),
        "histories_encoded": encoded,
        "measure": cfg.measure,
        "mean": cfg.mean,
    }
    log.info(
        "z: %d queries, %d computed (%d unique), %d without a full history, %d histories encoded",
        report["queries"],
        report["computed"],
        report["unique_queries"],
        report["no_history"],
        encoded,
    )
    return z.to(scenes.z.device), report


def compute_z_reference(
    model: LitPredictor,
    tracks: pd.DataFrame | TrackIndex,
    scenes: ScenarioBatch,
    config: Mapping[str, Any] | ZConfig | None = None,
) -> tuple[torch.Tensor, dict[str, Any]]:
    """The same z computed the plain way: every query on its own, no shared encodings.

    Each (scenario, neighbour, step) query is built like a training sample
    (:meth:`SampleSet.collate`, so its own target and neighbour histories are encoded for it
    alone), run through the full network with one 25-step decode (of every manoeuvre class for
    ``mean: mixture``), and its first points used. For tests and the benchmark.
    """
    cfg, index, net, device = _prepare(model, tracks, config)
    sampling = model.sampling
    n = cfg.n_steps
    q = _queries(index, scenes, sampling, n)
    weights_np, steps = _interpolation_weights(n, sampling.frame_step)
    weights = torch.from_numpy(weights_np.astype(np.float32)).to(device)
    z_valid = np.zeros(len(q.rows))
    encoded = 0
    with torch.inference_mode():
        for start in range(0, len(q.rows), cfg.batch_size):
            rows = q.rows[start : start + cfg.batch_size]
            ptr, nbr_rows, nbr_cells = index.grid_neighbours(rows, sampling)
            zeros = np.zeros(len(rows), dtype=np.int64)
            fut_len = np.minimum(index.rows_ahead(rows) // sampling.frame_step, sampling.future_len)
            samples = SampleSet(
                index, sampling, rows, ptr, nbr_rows, nbr_cells, fut_len, zeros, zeros
            )
            batch = samples.collate(np.arange(len(rows))).to(device)
            encoded += len(rows) + len(nbr_rows)
            ctx = net.encode_batch(batch.hist, batch.nbrs, batch.nbr_index)
            velocity = CSLSTM.last_step(batch.hist)
            if cfg.mean == "mixture" and net.config.use_maneuvers:
                pred, log_prob = net.decode_all(ctx, velocity)
                w = torch.softmax(log_prob, dim=1)[:, :, None, None]
                mean = (w * pred[..., :2]).sum(1)
                second = (w * (pred[..., 2:4] ** 2 + pred[..., :2] ** 2)).sum(1)
                sd = torch.sqrt((second - mean**2).clamp(min=0.0).sum(-1))
            else:
                # One full decode of the likeliest class (the mean of the one Gaussian without
                # manoeuvres): the 25 steps, of which z uses the first.
                pred = _decode_likeliest(net, ctx, velocity)
                mean, sd = pred[..., :2], torch.linalg.vector_norm(pred[..., 2:4], dim=-1)
            mean, sd = mean[:, :steps], sd[:, :steps]
            obs = _observed(index, rows, n, device)
            z_valid[start : start + len(rows)] = _z_values(
                mean, sd, obs, weights, cfg.measure
            ).cpu()
    z = torch.zeros(scenes.neighbour_mask.shape, dtype=torch.float64)
    z.view(-1)[torch.from_numpy(q.flat)] = torch.from_numpy(z_valid)
    report = {**q.counts, "histories_encoded": encoded, "measure": cfg.measure, "mean": cfg.mean}
    return z.to(scenes.z.device), report
