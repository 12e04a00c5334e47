"""Generating the synthetic world: every period's files, then a manifest that vouches for them.

The manifest (``manifest.json``) is written last and holds the config and the sha256 of every
file, so a folder without one is an interrupted generation, and a manifest whose config differs
from the one asked for marks a stale world.
"""

from __future__ import annotations

import json
import logging
import time
import zlib
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from unpred import __version__
from unpred.data.synthetic.ngsim_writer import period_files, write_period_files
from unpred.data.synthetic.parameters import SyntheticConfig
from unpred.data.synthetic.traffic import simulate_period
from unpred.utils.artefacts import atomic_write_text, file_digest
from unpred.utils.errors import ConfigError

log = logging.getLogger(__name__)

MANIFEST = "manifest.json"
GENERATOR_VERSION = 1
"""Bumped whenever the same config would generate different files."""


def period_rng(seed: int, period: str) -> np.random.Generator:
    """The period's own random stream: independent of which other periods are generated."""
    return np.random.default_rng(np.random.SeedSequence([seed, zlib.crc32(period.encode())]))


def generate_world(
    out_dir: str | Path,
    config: SyntheticConfig,
    periods: Sequence[str] = ("t0", "t1", "t2"),
) -> dict[str, Path]:
    """Write ``trajectories-{p}.txt``, ``erratic-{p}.csv``, ``lane_changes-{p}.csv`` per period.

    Returns the paths keyed by file stem (``"trajectories-t0"``, ...) plus ``"manifest"``.
    Any manifest already in ``out_dir`` is removed first, so the folder is marked
    incomplete until the new one is written. The same config gives byte-identical files.
    """
    out_dir = Path(out_dir)
    unknown = [p for p in periods if p not in config.periods]
    if unknown:
        raise ConfigError(f"unknown period(s) {unknown}; the config has {sorted(config.periods)}")
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / MANIFEST).unlink(missing_ok=True)
    order = list(config.periods)
    paths: dict[str, Path] = {}
    for period in periods:
        started = time.perf_counter()
        result = simulate_period(config, config.periods[period], period_rng(config.seed, period))
        files = period_files(result, config, order.index(period))
        paths.update(write_period_files(files, out_dir, period))
        elapsed = time.perf_counter() - started
        log.info("synthetic period %s: %d rows in %.1f s", period, len(result.idx), elapsed)
    manifest = {
        "generator_version": GENERATOR_VERSION,
        "unpred_version": __version__,
        "config": config.to_dict(),
        "periods": list(periods),
        "files": {path.name: file_digest(path) for path in paths.values()},
    }
    atomic_write_text(out_dir / MANIFEST, json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    paths["manifest"] = out_dir / MANIFEST
    return paths


def read_manifest(out_dir: str | Path) -> dict | None:
    """The manifest of a complete world in ``out_dir``, or None where there is none."""
    path = Path(out_dir) / MANIFEST
    if not path.is_file():
        return None
    return json.loads(path.read_text())


def world_is_current(out_dir: str | Path, config: SyntheticConfig, periods: Sequence[str]) -> bool:
    """True when ``out_dir`` holds a complete world made by this generator from ``config``.

    Checks the manifest's version, config and periods, and that every listed file still has
    the recorded digest (an edited or truncated file makes the world stale).
    """
    manifest = read_manifest(out_dir)
    if manifest is None:
        return False
    if manifest.get("generator_version") != GENERATOR_VERSION:
        return False
    if manifest.get("config") != json.loads(json.dumps(config.to_dict())):
        return False
    if not set(periods) <= set(manifest.get("periods", [])):
        return False
    for name, digest in manifest.get("files", {}).items():
        path = Path(out_dir) / name
        if not path.is_file() or file_digest(path) != digest:
            return False
    return True
