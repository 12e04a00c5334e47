"""The known-answer check's decision rule and command (docs/selfcheck.md).

The check itself builds two whole known-answer worlds (about 30 minutes each on one core), so
it is an experiment with its own commands (docs/selfcheck.md), not a test; these tests check
its rule, its report and its command line on small metrics files.
"""

import json
import sys
from pathlib import Path

import pytest
from app_helpers import (
    assert_bad_input_names_the_key,
    assert_cfg_job_shows_every_key,
    assert_python_m_refuses_a_typo,
    run_in_process,
)
from hydra import compose, initialize_config_dir

from unpred.experiments.known_answer import CONFIG_NAME, KnownAnswerConfig, check, main
from unpred.utils.cli import CONF_DIR


def command(tmp_path, *overrides: str) -> int:
    """Exit status of ``python -m unpred.experiments.known_answer OVERRIDES``, run in-process
    (Hydra's own files in tmp_path)."""
    return run_in_process(main, tmp_path, *overrides)


def write_metrics(
    folder, joint, fixed=(-0.001, 0.001), control=None, joint_mean=None, placebo="same"
):
    """metrics.json with the two-stage interval of the median ``joint`` of baseline vs
    unpredictability (of the mean: ``joint_mean``, by default the same), that of the shuffled
    placebo vs unpredictability ``placebo`` (by default ``joint``; None: none) and the
    weights-fixed one ``fixed``."""
    folder.mkdir(parents=True, exist_ok=True)
    metrics = {
        "test/diff_mean": (fixed[0] + fixed[1]) / 2,
        "test/diff_ci_low": fixed[0],
        "test/diff_ci_high": fixed[1],
        "test/wilcoxon_p": 0.01,
    }
    placebo = joint if placebo == "same" else placebo
    for group, pair, interval in (
        ("two_stage_median", "baseline", joint),
        ("two_stage", "baseline", joint_mean or joint),
        ("two_stage_median", "placebo_shuffled", placebo),
        ("two_stage", "placebo_shuffled", placebo),
    ):
        if interval is None:
            continue
        stem = f"test/{group}/{pair}_vs_unpredictability"
        metrics.update(
            {
                f"{stem}/point": sum(interval) / 2,
                f"{stem}/ci_low": interval[0],
                f"{stem}/ci_high": interval[1],
                f"{stem}/share_positive": 0.9,
                f"{stem}/n_resamples": 100.0,
            }
        )
    if control:
        for stat, value in zip(("mean", "ci_low", "ci_high"), control, strict=True):
            metrics[f"test/labels_vs_unpredictability/diff_{stat}"] = value
        metrics["test/labels_vs_unpredictability/diff_wilcoxon_p"] = 0.5
    (folder / "metrics.json").write_text(json.dumps(metrics))
    return folder


@pytest.mark.parametrize(
    "on, off, passed",
    [
        ((0.001, 0.004), (-0.002, 0.002), True),
        ((-0.001, 0.004), (-0.002, 0.002), False),  # not found with the effect
        ((0.001, 0.004), (0.001, 0.003), False),  # "found" without it: not specific
        ((0.001, 0.004), (-0.003, -0.001), True),  # worse without it: no improvement claimed
    ],
)
def test_check_reads_both_worlds_and_decides(tmp_path, on, off, passed):
    a = write_metrics(tmp_path / "on", on, control=(0.0, -0.1, 0.1))
    b = write_metrics(tmp_path / "off", off)
    ok, text = check(a, b)
    assert ok is passed and ("PASSED" in text) is passed
    assert ("lies below 0" in text) is (off[1] < 0)
    assert "| baseline - unpredictability, median, two-stage |" in text
    assert "| baseline - unpredictability, mean, two-stage |" in text
    assert "| labels - unpredictability, mean, weights fixed, Wilcoxon p |" in text
    status = command(tmp_path, f"effect_on={a}", f"effect_off={b}", f"out={tmp_path / 'r.md'}")
    assert status == (0 if passed else 1)
    assert (tmp_path / "r.md").read_text() == text


def test_the_two_stage_interval_decides_not_the_weights_fixed_one(tmp_path):
    # Without the effect the weights-fixed interval lies above 0 (two different weight
    # vectors), but over training resamples the difference is not significant: passed.
    a = write_metrics(tmp_path / "on", (0.002, 0.01), fixed=(-0.001, 0.001))
    b = write_metrics(tmp_path / "off", (-0.004, 0.02), fixed=(0.003, 0.012))
    assert check(a, b)[0] is True


def test_beating_the_baseline_alone_is_not_an_effect_of_z(tmp_path):
    # The aware reward beats the baseline in both worlds but the placebo in neither: its two
    # extra features help whatever z they read. Found needs both; absent looks at the placebo.
    a = write_metrics(tmp_path / "on", (0.002, 0.01), placebo=(-0.002, 0.003))
    b = write_metrics(tmp_path / "off", (0.002, 0.01), placebo=(-0.002, 0.003))
    ok, text = check(a, b)
    assert ok is False and "the effect is not found" in text
    assert "no effect of z is claimed" in text
    c = write_metrics(tmp_path / "on2", (0.002, 0.01), placebo=(0.001, 0.004))
    assert check(c, b)[0] is True


def test_the_median_decides_unless_the_mean_is_asked_for(tmp_path):
    # A few plans that switch local optimum pull the mean's interval below 0; the median's
    # stays above it.
    a = write_metrics(tmp_path / "on", (0.002, 0.01), joint_mean=(-0.03, 0.02))
    b = write_metrics(tmp_path / "off", (-0.002, 0.002))
    ok, text = check(a, b)
    assert ok is True and "the median two-stage interval" in text
    assert check(a, b, statistic="mean")[0] is False
    assert command(tmp_path, f"effect_on={a}", f"effect_off={b}", "statistic=mean") == 1


def test_a_world_without_the_two_stage_interval_is_bad_input(tmp_path, capsys):
    a = write_metrics(tmp_path / "on", (0.001, 0.004))
    b = write_metrics(tmp_path / "off", None, placebo=None)
    assert command(tmp_path, f"effect_on={a}", f"effect_off={b}") == 2
    err = capsys.readouterr().err
    assert "two_stage.resamples" in err and "off/metrics.json" in err
    assert "median in two_stage.statistics" in err
    c = write_metrics(tmp_path / "off2", (0.001, 0.004), placebo=None)
    assert command(tmp_path, f"effect_on={a}", f"effect_off={c}") == 2
    assert "[placebo_shuffled, unpredictability] in two_stage.comparisons" in (
        capsys.readouterr().err
    )


def test_check_names_a_folder_without_metrics(tmp_path, capsys):
    assert command(tmp_path, f"effect_on={tmp_path / 'nothing'}", f"effect_off={tmp_path}") == 2
    assert "metrics.json" in capsys.readouterr().err


def test_bad_keys_and_values_are_bad_input_naming_the_key(tmp_path, capsys):
    a = write_metrics(tmp_path / "on", (0.001, 0.004))
    folders = (f"effect_on={a}", f"effect_off={a}")
    assert_bad_input_names_the_key(
        command,
        tmp_path,
        capsys,
        (
            ((*folders, "statistc=mean"), "'statistc'"),  # typo: fails at composition
            ((*folders, "+statistc=mean"), "statistc"),  # even when appended
            ((*folders, "statistic=mode"), "statistic: 'mode'"),
            ((f"effect_on={a}",), "effect_off"),  # left ???
        ),
    )


def test_the_command_shows_every_key_and_keeps_hydra_files_out_of_the_current_folder(
    tmp_path, capsys
):
    assert_cfg_job_shows_every_key(command, tmp_path, capsys, KnownAnswerConfig)
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(CONFIG_NAME, return_hydra_config=True)
    assert cfg.hydra.run.dir.startswith("outputs/known_answer/")
    assert cfg.hydra.job.name == "known_answer"


@pytest.mark.slow
def test_python_m_exits_2_on_a_typo_naming_the_key(tmp_path):
    assert_python_m_refuses_a_typo(
        "unpred.experiments.known_answer",
        ["effect_on=a", "efect_off=b"],
        tmp_path,
        "error: Could not override 'efect_off': Key 'efect_off' not in 'KnownAnswerConfig'",
    )


def test_involved_lane_changes_match_the_ground_truth_nearest_in_frame(tmp_path):
    import torch

    sys.path.insert(0, str(Path(__file__).parent))
    from scenario_factory import lane_change_batch

    from unpred.experiments.known_answer import involved_lane_changes

    scenes = lane_change_batch(n=4, k=5)
    scenes.period = ["t0", "t0", "t0", "t1"]
    scenes.ego_ids[:] = torch.tensor([7, 7, 8, 7])
    scenes.lc_frame[:] = torch.tensor([100, 302, 50, 100])
    (tmp_path / "lane_changes-t0.csv").write_text(
        "vehicle_id,frame,involved_erratic\n7,101,1\n7,300,0\n8,90,1\n"
    )
    (tmp_path / "lane_changes-t1.csv").write_text("vehicle_id,frame,involved_erratic\n9,100,1\n")
    # 7@100 -> 101 (involved); 7@302 -> 300 (not); 8@50 -> 90 is 40 frames off; 7 not in t1.
    assert involved_lane_changes(scenes, tmp_path).tolist() == [True, False, False, False]
