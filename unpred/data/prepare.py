"""Prepare a dataset: read -> smooth -> find lane changes -> build scenarios -> save per split.

Run it alone with ``python prepare.py [data=ngsim_us101 data.root=...]``; the pipeline calls
:func:`prepare`. Outputs in ``cache_dir/<fingerprint>/``, so that preparations
with other settings (a sweep over the smoothing width, say) sit side by side and jobs running
in parallel never write the same file with different contents:
- ``tracks.pt``: the smoothed canonical tracks table (for the predictor and z),
- ``scenarios-{train,val,test}.pt``: :class:`ScenarioBatch` per split,
- ``report.json``: the data report (counts per stage).
Every file also stores the fingerprint of the config and the input files' bytes, which the
loaders check; a rerun with the same inputs reuses the folder.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm.auto import tqdm

from unpred.data.extract import build_scenarios
from unpred.data.lane_changes import find_lane_changes
from unpred.data.readers import check_inputs_exist, input_files, read_dataset
from unpred.data.report import DataReport
from unpred.data.scenarios import ScenarioBatch
from unpred.data.smoothing import smooth_tracks
from unpred.data.splits import SPLITS
from unpred.data.synthetic import SyntheticConfig, generate_world, world_is_current
from unpred.data.tracks import DT, load_tracks, save_tracks
from unpred.utils.artefacts import fingerprint, stored_fingerprint
from unpred.utils.options import build

log = logging.getLogger(__name__)

PREPARE_VERSION = 2
"""Bump when the preparation code changes what it produces, so old caches count as stale."""

STEPS = ("read", "smooth", "lane changes", "scenarios", "save")
"""The steps of a preparation, as its progress bar counts them."""


@dataclass
class PreparedData:
    """Where a prepared dataset lies and what it was made from."""

    out_dir: Path
    fingerprint: str
    reused: bool
    _tracks: Any = field(default=None, repr=False, compare=False)

    @property
    def tracks_path(self) -> Path:
        return self.out_dir / "tracks.pt"

    def scenario_path(self, split: str) -> Path:
        return self.out_dir / f"scenarios-{split}.pt"

    @property
    def report_path(self) -> Path:
        return self.out_dir / "report.json"

    def paths(self) -> list[Path]:
        return [self.tracks_path, *(self.scenario_path(s) for s in SPLITS)]

    def load_tracks(self):
        """The smoothed tracks table, read once: the predictor and z stages both need it."""
        if self._tracks is None:
            self._tracks = load_tracks(self.tracks_path, self.fingerprint)
        return self._tracks

    def load_scenarios(self, split: str) -> ScenarioBatch:
        return ScenarioBatch.load(self.scenario_path(split), self.fingerprint)[0]

    def report(self) -> dict[str, Any]:
        return json.loads(self.report_path.read_text())


def ensure_synthetic_world(data_cfg: dict[str, Any]) -> None:
    """Generate the synthetic world into ``data.root`` unless an identical one is there."""

    root = Path(str(data_cfg["root"]))
    config = build(SyntheticConfig, data_cfg.get("generator"), "data.generator")
    periods = tuple(data_cfg["periods"])
    if world_is_current(root, config, periods):
        return
    log.info("generating the synthetic world into %s", root)
    generate_world(root, config, periods=periods)


def preparation_fingerprint(data_cfg: dict[str, Any], preprocess_cfg: dict[str, Any]) -> str:
    """Fingerprint of what determines the prepared data: config (less paths) and input bytes."""

    check_inputs_exist(data_cfg)
    config = {
        "data": {k: v for k, v in data_cfg.items() if k not in ("root", "generate")},
        "preprocess": preprocess_cfg,
        "dt": DT,
        "version": PREPARE_VERSION,
    }
    return fingerprint(config, input_files(data_cfg))


def prepare(
    data_cfg: dict[str, Any],
    preprocess_cfg: dict[str, Any],
    cache_dir: str | Path,
    force: bool = False,
) -> PreparedData:
    """Prepare one dataset into ``cache_dir/<fingerprint>``, reused when complete (unless force)."""
    if data_cfg.get("generate"):
        ensure_synthetic_world(data_cfg)
    fp = preparation_fingerprint(data_cfg, preprocess_cfg)
    prepared = PreparedData(Path(cache_dir) / fp, fp, reused=False)
    stored = [stored_fingerprint(p) for p in prepared.paths()]
    if not force and all(s == fp for s in stored) and prepared.report_path.is_file():
        log.info("prepared data in %s is up to date: reusing it", prepared.out_dir)
        prepared.reused = True
        return prepared
    log.info("preparing %s into %s", data_cfg["name"], prepared.out_dir)
    _compute(data_cfg, preprocess_cfg, prepared)
    return prepared


def _compute(data_cfg: dict[str, Any], pre: dict[str, Any], prepared: PreparedData) -> None:
    report = DataReport()
    # Reading dominates and has its own bar over periods; smoothing and extraction work on
    # every vehicle at once, so this bar counts steps rather than vehicles.
    with tqdm(
        total=len(STEPS), desc=f"preparing {data_cfg['name']}", unit="step", leave=False
    ) as bar:
        with _step(bar, "read"):
            tracks = read_dataset(data_cfg, report, max_gap_s=float(pre["max_gap_s"]))
        with _step(bar, "smooth"):
            tracks = smooth_tracks(tracks, smoothing_s=float(pre["smoothing_s"]))
        with _step(bar, "lane changes"):
            lane_changes = find_lane_changes(
                tracks,
                debounce_s=float(pre["debounce_s"]),
                excluded_lanes=tuple(data_cfg.get("excluded_lanes") or ()),
                report=report,
            )
        with _step(bar, "scenarios"):
            scenarios = build_scenarios(
                tracks,
                lane_changes,
                before_s=float(pre["before_s"]),
                after_s=float(pre["after_s"]),
                centreline_band_m=float(pre["centreline_band_m"]),
                split_fractions=(float(pre["split"]["train"]), float(pre["split"]["val"])),
                report=report,
            )
        for split in SPLITS:
            report.count("scenarios", split, len(scenarios[split]))
        with _step(bar, "save"):
            save_tracks(prepared.tracks_path, tracks, prepared.fingerprint)
            for split in SPLITS:
                scenarios[split].save(prepared.scenario_path(split), prepared.fingerprint)
            report.save(prepared.report_path)
    report.log_summary()


@contextmanager
def _step(bar: tqdm, name: str) -> Iterator[None]:
    """Show ``name`` on the bar while the step runs; count it when it is done."""
    assert name in STEPS, name
    bar.set_postfix_str(name)
    log.info("%s: %s", bar.desc, name)
    yield
    bar.update()
