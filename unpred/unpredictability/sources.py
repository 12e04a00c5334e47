"""Where the z of phi_pz / phi_fz comes from: the measure itself, or a placebo of it.

Notation: N scenarios, M = 4 neighbour slots, K+1 steps; z (N, M, K+1) with a neighbour's
z meaningful where ``neighbour_mask`` is True (0 elsewhere). A *series* is one (scenario,
slot) with its neighbour present at some step.

Sources (``reward.models.<name>.z``):
- ``observed``: the z of ``predictor.z`` (the predictor's recent error,
docs/method/unpredictability.md).
- ``sigma``: the predictor's own predicted uncertainty as z (``predictor.z.measure: sigma``).
- ``before_start``: the observed measure over a window that ends at the scenario start and
  held over the horizon (``predictor.z.window: before_start``), so that z cannot react to the
  lane change it is meant to explain.
- ``shuffled``: placebo; the observed z series are permuted across neighbours and scenarios
  of the split: a neighbour receives the whole z series of another (scenario, slot), so the
  marginal distribution and the temporal structure of z are kept but its link to that car's
  behaviour is cut. Where the donor was absent at a step the recipient is present, the
  donor's nearest present value is used (earlier first).
- ``stratified``: placebo; the observed z series are permuted as for ``shuffled``, but only
  within strata of the same neighbour slot, period (and dataset), and bin of the
  neighbour's mean speed and of its mean distance to the ego over the window
  (``STRATIFIED_BINS`` quantile bins of each, over the split's series of that slot). A gain of
  the observed z over this placebo is a gain beyond what the slot, speed, gap and traffic
  state explain. A stratum with a single series keeps its own z (``stratified_z`` counts
  them).
- ``noise``: placebo; every present entry is an independent draw from the empirical
  distribution of the split's observed z (the same marginal, no structure at all).
- ``labels``: positive control, synthetic world only; z = ``label_z_m`` for a neighbour the
  generator made erratic (``erratic-<period>.csv``), 0 otherwise: the z a perfect measure
  would give. With the planted effect on, it shows what the IRL and the planner can find
  when z tells erratic drivers apart; the gap to ``observed`` is what the measure loses.
The paper's caveat is that any extra, sufficiently uncorrelated feature might improve the
fit; a reward with the same two extra features on a placebo z measures that baseline effect.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import torch

from unpred.data.scenarios import ScenarioBatch
from unpred.utils.errors import ConfigError, DataError

OBSERVED, SIGMA, SHUFFLED, NOISE, LABELS = "observed", "sigma", "shuffled", "noise", "labels"
STRATIFIED, BEFORE_START = "stratified", "before_start"
Z_SOURCES = (OBSERVED, SIGMA, BEFORE_START, SHUFFLED, STRATIFIED, NOISE, LABELS)
PREDICTOR_VARIANTS = {SIGMA: {"measure": "sigma"}, BEFORE_START: {"window": "before_start"}}
"""Sources computed by the predictor with ``predictor.z`` options replaced (besides observed)."""
PLACEBOS = (SHUFFLED, STRATIFIED, NOISE)
STRATIFIED_BINS = 4
"""Quantile bins of the neighbour's mean speed, and of its mean gap to the ego, per slot."""
"""Sources derived from the observed z by a seeded transform (no predictor pass)."""


def check_source(source: str, where: str) -> str:
    if source not in Z_SOURCES:
        raise ConfigError(f"{where}={source!r}; expected one of {Z_SOURCES}")
    return source


def placebo_rng(seed: int, split: str, source: str) -> np.random.Generator:
    """One generator per (seed, split, source): the same config gives the same placebo."""
    words = [int(seed), *(ord(ch) for ch in f"{split}/{source}")]
    return np.random.default_rng(words)


def placebo_z(scenes: ScenarioBatch, source: str, rng: np.random.Generator) -> torch.Tensor:
    """(N, M, K+1) placebo z of ``source`` (one of ``PLACEBOS``) from ``scenes.z``."""
    if source == SHUFFLED:
        return shuffled_z(scenes.z, scenes.neighbour_mask, rng)
    if source == STRATIFIED:
        return stratified_z(scenes, rng)[0]
    if source == NOISE:
        return noise_z(scenes.z, scenes.neighbour_mask, rng)
    raise ConfigError(f"z source {source!r} is not a placebo; expected one of {PLACEBOS}")


def noise_z(z: torch.Tensor, mask: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
    """Independent draws from the present entries of z (N, M, K+1) at every present entry."""
    values = z[mask].cpu().numpy()
    out = np.zeros(tuple(z.shape))
    present = mask.cpu().numpy()
    if values.size:
        out[present] = rng.choice(values, size=int(present.sum()), replace=True)
    return torch.from_numpy(out).to(z)


def shuffled_z(z: torch.Tensor, mask: torch.Tensor, rng: np.random.Generator) -> torch.Tensor:
    """Whole z series (N, M, K+1) permuted across the present (scenario, slot) series."""
    n, m, _ = z.shape
    return _permuted_within(z, mask, np.zeros(n * m, dtype=np.int64), rng)


def stratified_z(scenes: ScenarioBatch, rng: np.random.Generator) -> tuple[torch.Tensor, dict]:
    """z series (N, M, K+1) permuted within strata of slot, period, speed bin and gap bin.

    Returns the placebo z and a report: ``strata`` (non-empty strata), ``series``,
    ``singletons`` (series alone in their stratum, which keep their own z).
    """
    strata = series_strata(scenes)
    present = scenes.neighbour_mask.cpu().numpy().reshape(len(strata), -1).any(axis=1)
    sizes = np.bincount(strata[present]) if present.any() else np.zeros(0, dtype=np.int64)
    report = {
        "strata": int((sizes > 0).sum()),
        "series": int(present.sum()),
        "singletons": int((sizes == 1).sum()),
    }
    return _permuted_within(scenes.z, scenes.neighbour_mask, strata, rng), report


def series_strata(scenes: ScenarioBatch, bins: int = STRATIFIED_BINS) -> np.ndarray:
    """(N * M,) stratum id of each (scenario, slot) series, row-major as z.view(N * M, K+1).

    Strata: slot x (dataset, period) x quantile bin of the neighbour's mean speed x quantile
    bin of its mean distance to the recorded ego, the means over its present steps; the bin
    edges are the quantiles over the present series of the same slot in ``scenes``.
    """
    mask = scenes.neighbour_mask.cpu().numpy()  # (N, M, K1)
    n, m, _ = mask.shape
    weight = mask.astype(np.float64)
    count = np.maximum(weight.sum(axis=2), 1.0)
    speed = (scenes.neighbour_speed.cpu().numpy() * weight).sum(axis=2) / count
    ego = scenes.ego_states[:, None, :, :2].cpu().numpy()
    gap = np.linalg.norm(scenes.neighbour_pos.cpu().numpy() - ego, axis=-1)
    gap = (gap * weight).sum(axis=2) / count
    present = mask.any(axis=2)
    speed_bin = np.zeros((n, m), dtype=np.int64)
    gap_bin = np.zeros((n, m), dtype=np.int64)
    for slot in range(m):
        rows = present[:, slot]
        if rows.any():
            speed_bin[rows, slot] = _quantile_bins(speed[rows, slot], bins)
            gap_bin[rows, slot] = _quantile_bins(gap[rows, slot], bins)
    periods = [f"{d}/{p}" for d, p in zip(scenes.dataset, scenes.period, strict=True)]
    period_id = np.unique(np.asarray(periods, dtype=object), return_inverse=True)[1]
    period_id = np.broadcast_to(period_id.reshape(n, 1), (n, m))
    slot_id = np.broadcast_to(np.arange(m), (n, m))
    key = ((period_id * m + slot_id) * bins + speed_bin) * bins + gap_bin
    return key.reshape(-1).astype(np.int64)


def _quantile_bins(values: np.ndarray, bins: int) -> np.ndarray:
    """Bin 0..bins-1 of each value by the quantiles of ``values`` themselves."""
    edges = np.quantile(values, np.linspace(0.0, 1.0, bins + 1)[1:-1])
    return np.searchsorted(edges, values, side="right")


def _permuted_within(
    z: torch.Tensor, mask: torch.Tensor, strata: np.ndarray, rng: np.random.Generator
) -> torch.Tensor:
    """z (N, M, K+1) with the present series permuted among those of the same stratum (N*M,)."""
    values = z.cpu().numpy()
    present = mask.cpu().numpy()
    n, m, k1 = values.shape
    flat_values = values.reshape(n * m, k1)
    flat_present = present.reshape(n * m, k1)
    series = np.flatnonzero(flat_present.any(axis=1))
    out = np.zeros((n * m, k1))
    if series.size:
        # One permutation per stratum, strata in increasing id: with a single stratum this is
        # exactly the unstratified shuffle of the same generator.
        donors = np.empty_like(series)
        labels = strata[series]
        for stratum in np.unique(labels):
            members = np.flatnonzero(labels == stratum)
            donors[members] = series[members[rng.permutation(members.size)]]
        filled = _fill_absent(flat_values[donors], flat_present[donors])
        out[series] = np.where(flat_present[series], filled, 0.0)
    return torch.from_numpy(out.reshape(n, m, k1)).to(z)


def _fill_absent(values: np.ndarray, present: np.ndarray) -> np.ndarray:
    """(S, K+1) series with absent steps set to the nearest earlier present value, else the
    nearest later one. Every row has at least one present step."""
    k1 = values.shape[1]
    steps = np.arange(k1)
    earlier = np.maximum.accumulate(np.where(present, steps, -1), axis=1)
    later = np.minimum.accumulate(np.where(present, steps, k1)[:, ::-1], axis=1)[:, ::-1]
    source = np.where(earlier >= 0, earlier, later)
    return np.take_along_axis(values, source, axis=1)


def erratic_labels(root: str | Path, periods) -> dict[str, set[int]]:
    """Period -> ids of the vehicles the synthetic generator made erratic."""
    out = {}
    for period in periods:
        path = Path(root) / f"erratic-{period}.csv"
        if not path.is_file():
            raise ConfigError(
                f"z source 'labels' needs the synthetic world's erratic labels; {path} is missing"
            )
        table = pd.read_csv(path)
        missing = {"vehicle_id", "erratic"} - set(table.columns)
        if missing:
            raise DataError(f"columns {sorted(missing)} missing", file=str(path))
        out[str(period)] = set(table.loc[table["erratic"] == 1, "vehicle_id"].astype(int))
    return out


def labelled_z(scenes: ScenarioBatch, erratic: dict[str, set[int]], value: float) -> torch.Tensor:
    """(N, M, K+1): ``value`` where the present neighbour is labelled erratic, else 0."""
    ids = scenes.neighbour_ids.cpu().numpy()
    flags = np.array(
        [
            [int(i) in erratic.get(p, set()) for i in row]
            for p, row in zip(scenes.period, ids, strict=True)
        ],
        dtype=bool,
    ).reshape(ids.shape)
    z = torch.from_numpy(flags.astype(np.float64) * float(value))[:, :, None]
    return (z * scenes.neighbour_mask.cpu()).to(scenes.z)
