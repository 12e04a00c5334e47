"""Where the z of phi_pz / phi_fz comes from: the measure itself, or a placebo of it.

Notation: N scenarios, M = 4 neighbour slots, K+1 steps; z (N, M, K+1) with a neighbour's
z meaningful where ``neighbour_mask`` is True (0 elsewhere). A *series* is one (scenario,
slot) with its neighbour present at some step.

Sources (``reward.models.<name>.z``):
- ``observed``: the z of ``predictor.z`` (the predictor's recent error,
docs/method/unpredictability.md).
- ``sigma``: the predictor's own predicted uncertainty as z (``predictor.z.measure: sigma``).
- ``shuffled``: placebo; the observed z series are permuted across neighbours and scenarios
  of the split: a neighbour receives the whole z series of another (scenario, slot), so the
  marginal distribution and the temporal structure of z are kept but its link to that car's
  behaviour is cut. Where the donor was absent at a step the recipient is present, the
  donor's nearest present value is used (earlier first).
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
Z_SOURCES = (OBSERVED, SIGMA, SHUFFLED, NOISE, LABELS)
PLACEBOS = (SHUFFLED, NOISE)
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
    """(N, M, K+1) placebo z of ``source`` (``shuffled`` or ``noise``) from ``scenes.z``."""
    if source == SHUFFLED:
        return shuffled_z(scenes.z, scenes.neighbour_mask, rng)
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
    values = z.cpu().numpy()
    present = mask.cpu().numpy()
    n, m, k1 = values.shape
    flat_values = values.reshape(n * m, k1)
    flat_present = present.reshape(n * m, k1)
    series = np.flatnonzero(flat_present.any(axis=1))
    out = np.zeros((n * m, k1))
    if series.size:
        donors = series[rng.permutation(series.size)]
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
