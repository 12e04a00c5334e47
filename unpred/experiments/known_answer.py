"""The known-answer check (docs/method/synthetic_world.md): the same pipeline on the synthetic world
with the planted caution effect on and off; the unpredictability-aware reward must improve the fit
significantly with it, and not without it.

    python -m unpred.experiments.known_answer \\
        effect_on=outputs/synthetic/known_answer_effectTrue \\
        effect_off=outputs/synthetic/known_answer_effectFalse [split=test] [statistic=median] \\
        [out=self_check.md]

reads the two evaluated run folders' ``metrics.json``. "Significantly" is judged by the
two-stage interval of MEE_w - MEE_w+
(:mod:`unpred.evaluation.two_stage_intervals`: over resamples of the
training demonstrations and of the test trajectories), which evaluate.py writes for the
comparisons of ``two_stage`` in conf/evaluate.yaml (it needs ``[baseline, unpredictability]``
and ``[placebo_shuffled, unpredictability]``). With the effect, the aware reward must beat
both the baseline and the shuffled placebo (intervals above 0); without it, it must not beat
the placebo (docs/method/synthetic_world.md: not significantly better). Beating the baseline alone
is not taken as an effect of z: two extra features can absorb some of the baseline's misfit whatever
z they read, the paper's own caveat, and only the placebo separates that flexibility from z's
information. The interval is that of the median difference by default (``statistic=mean`` for the
mean): a few plans that switch local optimum dominate the mean of a few hundred differences. The
per-trajectory paired intervals (test trajectories resampled, weights fixed) of every comparison of
``paired_{split}`` are printed beside it; they do not decide, because they count any two different
weight vectors as different rewards (see that module).

Where the run folders hold their plans and the world its ground truth
(``lane_changes-<period>.csv``), the report also splits MEE_w - MEE_w+ into the lane changes
the planted effect can touch (an erratic target-lane leader or follower) and the others: the
effect should show in the first group only. Exit status 0 when the check passes, 1 when it
fails, 2 on bad input (one line on stderr naming the key or file). The keys and their defaults
are :class:`KnownAnswerConfig` (``--cfg job`` prints them); Hydra's own files go to
``outputs/known_answer/<date_time>`` (conf/known_answer.yaml).
"""

from __future__ import annotations

import json
import logging
import math
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import hydra
import numpy as np
import pandas as pd
import torch
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig

from unpred.data.scenarios import ScenarioBatch
from unpred.evaluation.metrics import mean_euclidean_error
from unpred.evaluation.statistics import paired_statistics
from unpred.evaluation.two_stage_intervals import STATISTICS
from unpred.experiments.two_stage import metric_group
from unpred.pipeline.models import AWARE, BASELINE
from unpred.pipeline.run import load_run_config
from unpred.utils.artefacts import atomic_write_text, load_tensors
from unpred.utils.cli import CONF_DIR, exits_cleanly, to_plain
from unpred.utils.errors import ConfigError, DataError, UnpredError
from unpred.utils.hydra_app import run_app
from unpred.utils.options import build

PLACEBO = "placebo_shuffled"
"""The control the check needs besides the baseline: z shuffled across neighbours."""

CONFIG_NAME = "known_answer"
"""The command's config, conf/known_answer.yaml."""

log = logging.getLogger(__name__)


@dataclass
class KnownAnswerConfig:
    """The keys of ``python -m unpred.experiments.known_answer`` (its config's schema)."""

    effect_on: str = MISSING  # evaluated run folder of the world with the planted effect
    effect_off: str = MISSING  # ... and of the world without it
    split: str = "test"  # the lane changes compared
    statistic: str = "median"  # of the two-stage interval that decides: median or mean
    aware: str = AWARE  # the z-aware reward model tested (e.g. unpredictability_before_start)
    placebo: str = PLACEBO  # the placebo model it must beat (e.g. placebo_stratified)
    out: str | None = None  # also write the report to this file


ConfigStore.instance().store(name=f"{CONFIG_NAME}_schema", node=KnownAnswerConfig)


def run_metrics(run_dir: Path) -> dict[str, float]:
    path = Path(run_dir) / "metrics.json"
    if not path.is_file():
        raise DataError("no metrics.json: run train.py and evaluate.py on it first", file=path)
    return json.loads(path.read_text())


def _comparisons(metrics: dict[str, float], split: str) -> dict[tuple[str, str], dict]:
    """(a, b) -> {mean, low, high, p} of every pooled paired comparison of ``split``."""
    out = {}
    main = f"{split}/diff"
    if f"{main}_mean" in metrics:
        out[(BASELINE, AWARE)] = {
            "mean": metrics[f"{main}_mean"],
            "low": metrics[f"{main}_ci_low"],
            "high": metrics[f"{main}_ci_high"],
            "p": metrics[f"{split}/wilcoxon_p"],
        }
    for key in metrics:
        if key.startswith(f"{split}/") and key.endswith("/diff_mean") and "_vs_" in key:
            pair = key[len(split) + 1 : -len("/diff_mean")]
            a, b = pair.split("_vs_", 1)
            stem = f"{split}/{pair}/diff"
            out[(a, b)] = {
                "mean": metrics[f"{stem}_mean"],
                "low": metrics[f"{stem}_ci_low"],
                "high": metrics[f"{stem}_ci_high"],
                "p": metrics[f"{stem}_wilcoxon_p"],
            }
    return out


def two_stage_by_pair(
    metrics: dict[str, float], split: str, statistic: str = "mean"
) -> dict[tuple[str, str], dict]:
    """(a, b) -> {point, low, high, share, n_resamples} of every two-stage interval of
    ``split`` for ``statistic`` (point: NaN in folders evaluated before it was stored)."""

    out = {}
    head = f"{split}/{metric_group(statistic)}/"
    for key in metrics:
        if key.startswith(head) and key.endswith("/ci_low"):
            pair = key[len(head) : -len("/ci_low")]
            a, b = pair.split("_vs_", 1)
            stem = head + pair
            out[(a, b)] = {
                "point": metrics.get(f"{stem}/point", math.nan),
                "low": metrics[f"{stem}/ci_low"],
                "high": metrics[f"{stem}/ci_high"],
                "share": metrics[f"{stem}/share_positive"],
                "n_resamples": int(metrics[f"{stem}/n_resamples"]),
            }
    return out


def _cell(c: dict | None) -> str:
    if c is None:
        return "–"
    return f"{c['mean']:+.4f} [{c['low']:+.4f}, {c['high']:+.4f}], p = {c['p']:.2g}"


def _two_stage_cell(c: dict | None) -> str:
    if c is None:
        return "–"
    return (
        f"{c['point']:+.4f} [{c['low']:+.4f}, {c['high']:+.4f}], "
        f"> 0 in {100 * c['share']:.0f} % of {c['n_resamples']}"
    )


def involved_lane_changes(scenes, root: Path) -> np.ndarray:
    """(N,) bool: the generator's ``involved_erratic`` flag of each scenario's lane change.

    A scenario is matched to the generator's lane change of its ego vehicle whose flip frame
    is nearest to ``lc_frame`` (the debounced label change can be a frame or two apart).
    """
    flags = np.zeros(len(scenes), dtype=bool)
    truth = {}
    for period in dict.fromkeys(scenes.period):
        path = Path(root) / f"lane_changes-{period}.csv"
        if not path.is_file():
            raise DataError("no ground-truth lane changes (not a synthetic world?)", file=path)
        truth[period] = pd.read_csv(path).groupby("vehicle_id")
    ego, frames = scenes.ego_ids.cpu().numpy(), scenes.lc_frame.cpu().numpy()
    for n, period in enumerate(scenes.period):
        try:
            rows = truth[period].get_group(int(ego[n]))
        except KeyError:
            continue
        nearest = rows.iloc[int(np.argmin(np.abs(rows["frame"].to_numpy() - frames[n])))]
        flags[n] = bool(nearest["involved_erratic"]) and abs(nearest["frame"] - frames[n]) <= 20
    return flags


def involved_breakdown(run_dir: Path, split: str, seed: int = 0) -> dict[str, dict]:
    """Paired MEE_w - MEE_w+ on the involved lane changes and on the others of ``split``."""

    run_dir = Path(run_dir)
    cfg = load_run_config(run_dir)
    scenes, _ = ScenarioBatch.load(run_dir / "z" / f"scenarios-{split}.pt")
    mee = {}
    for model in (BASELINE, AWARE):
        path = run_dir / "plans" / f"{model}-{split}.pt"
        if not path.is_file():
            raise DataError("no plans: run evaluate.py on this run folder", file=path)
        states = load_tensors(path)[0]["states"]
        mee[model] = mean_euclidean_error(states, scenes.ego_states)
    involved = torch.from_numpy(involved_lane_changes(scenes, Path(cfg["data"]["root"])))
    out = {}
    for name, rows in (("involved", involved), ("not involved", ~involved)):
        stats = paired_statistics(mee[BASELINE][rows], mee[AWARE][rows], seed=seed)
        out[name] = {
            "mean": stats["mean_diff"],
            "low": stats["ci_low"],
            "high": stats["ci_high"],
            "p": stats["wilcoxon_p"],
            "n": stats["n"],
        }
    return out


def check(
    on_dir: Path,
    off_dir: Path,
    split: str = "test",
    statistic: str = "median",
    aware: str = AWARE,
    placebo: str = PLACEBO,
) -> tuple[bool, str]:
    """(passed, Markdown report) of the known-answer check on two evaluated run folders;
    decided on the two-stage interval of ``statistic`` (mean or median) of the ``aware``
    model against the baseline and against ``placebo``."""
    if statistic not in STATISTICS:
        raise ConfigError(f"statistic: {statistic!r}; expected one of {sorted(STATISTICS)}")
    on_metrics, off_metrics = run_metrics(on_dir), run_metrics(off_dir)
    on, off = _comparisons(on_metrics, split), _comparisons(off_metrics, split)
    # The deciding statistic's rows first.
    joints = {
        s: (two_stage_by_pair(on_metrics, split, s), two_stage_by_pair(off_metrics, split, s))
        for s in sorted(STATISTICS, key=lambda name: name != statistic)
    }
    on2, off2 = joints[statistic]
    main, control = (BASELINE, aware), (placebo, aware)
    for name, table, joint, where in (
        ("effect on", on, on2, on_dir),
        ("effect off", off, off2, off_dir),
    ):
        if main not in table:
            raise DataError(f"no paired {split} statistics ({name}): run evaluate.py", file=where)
        for pair in (main, control):
            if pair not in joint:
                raise DataError(
                    f"no two-stage interval ({statistic}) of {pair[0]} vs {pair[1]} on {split} "
                    f"({name}): run evaluate.py with two_stage.resamples > 0, {split} in "
                    f"two_stage.splits, {statistic} in two_stage.statistics and "
                    f"[{pair[0]}, {pair[1]}] in two_stage.comparisons",
                    file=Path(where) / "metrics.json",
                )
    found, _ = effect_of_z(on2[main]["low"], on2[control]["low"])
    _, absent = effect_of_z(off2[main]["low"], off2[control]["low"])
    lines = [
        f"### Known-answer check ({split} lane changes, pooled)",
        "",
        "| MEE_a - MEE_b (m) [95 % CI] | planted effect on | effect off |",
        "|---|---|---|",
    ]
    for name, (j_on, j_off) in joints.items():
        for pair in dict.fromkeys([*j_on, *j_off]):
            cells = [_two_stage_cell(j.get(pair)) for j in (j_on, j_off)]
            lines.append(f"| {pair[0]} - {pair[1]}, {name}, two-stage | {cells[0]} | {cells[1]} |")
    for pair in dict.fromkeys([*on, *off]):
        cells = [_cell(on.get(pair)), _cell(off.get(pair))]
        lines.append(
            f"| {pair[0]} - {pair[1]}, mean, weights fixed, Wilcoxon p | {cells[0]} | {cells[1]} |"
        )
    try:
        parts = {w: involved_breakdown(d, split) for w, d in (("on", on_dir), ("off", off_dir))}
    except (UnpredError, FileNotFoundError, KeyError) as err:
        log.info("no breakdown by involvement: %s", err)
        parts = None
    if parts is not None:
        for group in ("involved", "not involved"):
            cells = [
                f"{_cell(parts[w][group])} (n = {parts[w][group]['n']})" for w in ("on", "off")
            ]
            lines.append(
                f"| {BASELINE} - {AWARE}, mean, weights fixed, {group} | {cells[0]} | {cells[1]} |"
            )
    lines += [
        "",
        "Two-stage: over joint resamples of the training demonstrations and the test "
        f"trajectories (the check's criterion: the {statistic}); weights fixed: over test "
        "trajectories only.",
        "",
        f"- with the effect, the {statistic} two-stage interval of {aware}'s improvement over "
        f"{BASELINE} {position(on2[main]['low'], on2[main]['high'])}, over {placebo} "
        f"{position(on2[control]['low'], on2[control]['high'])}: the effect is "
        + ("found." if found else "not found."),
        f"- without it, over {placebo} it {position(off2[control]['low'], off2[control]['high'])}"
        f", over {BASELINE} {position(off2[main]['low'], off2[main]['high'])}: "
        + ("no effect of z is claimed." if absent else "an effect of z is claimed."),
        f"- check: {'PASSED' if found and absent else 'FAILED'}.",
        "",
    ]
    return found and absent and not math.isnan(on2[main]["low"]), "\n".join(lines)


def effect_of_z(low_vs_baseline: float, low_vs_placebo: float) -> tuple[bool, bool]:
    """(found, absent) from the lower ends of the aware reward's improvement intervals.

    Found: it beats the baseline and the placebo. Absent: it does not beat the placebo;
    beating the baseline alone is the two extra features' flexibility, whatever z they read.
    """
    return low_vs_baseline > 0 and low_vs_placebo > 0, not low_vs_placebo > 0


def position(low: float, high: float) -> str:
    """Where an interval lies relative to 0, in words."""
    if low > 0:
        return "lies above 0"
    if high < 0:
        return "lies below 0 (the aware reward fits worse)"
    return "contains 0"


def run_check(check: Callable[[], tuple[bool, str]], out: Path | None) -> int:
    """Print a check's report (and write it to ``out``); exit status 0 when it passed, 1 when
    it failed, 2 on bad input (the error names the file)."""
    try:
        passed, text = check()
    except UnpredError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    print(text)
    if out is not None:
        atomic_write_text(out, text)
    return 0 if passed else 1


def known_answer_check(options: KnownAnswerConfig) -> int:
    """Run the check the command line asks for; its exit status (see :func:`run_check`)."""
    return run_check(
        lambda: check(
            Path(options.effect_on),
            Path(options.effect_off),
            options.split,
            options.statistic,
            options.aware,
            options.placebo,
        ),
        None if options.out is None else Path(options.out),
    )


@hydra.main(config_path=CONF_DIR, config_name=CONFIG_NAME, version_base="1.3")
@exits_cleanly
def main(cfg: DictConfig) -> None:
    """The command: exits 0 when the check passes, 1 when it fails, 2 on bad input."""
    sys.exit(known_answer_check(build(KnownAnswerConfig, to_plain(cfg), CONFIG_NAME)))


if __name__ == "__main__":
    sys.exit(run_app(main))
