"""The line under a run's tables that says the measured error rates of its effect test
(unpred.pipeline.calibrated), from a calibration report as the study writes it."""

import json

import pytest

from unpred.experiments.calibration_report import write_report
from unpred.pipeline.calibrated import CALIBRATION_REPORT, calibration_note

OPTIONS = {
    "estimator": "demonstration",
    "z": "observed",
    "z_features": None,
    "z_shrink": None,
    "placebo": "shuffled",
    "c_p": 3e5,
    "c_f": 3e5,
    "theta_pz": 3.0,
    "bootstrap": "linearised",
    "plans": "continued",
}
RUN_FEATURES = {"c_p": 3e5, "c_f": 3e5, "z_shrink": "ratio", "z_features": "paper"}


@pytest.fixture
def report(tmp_path):
    """A study of one configuration: 9 of 10 planted replicates found, 1 of 10 null ones."""
    folder = tmp_path / "replicates" / "cfg"
    folder.mkdir(parents=True)
    for condition, found in (("planted", [True] * 9 + [False]), ("absent", [True] + [False] * 9)):
        for i, hit in enumerate(found):
            record = {"options": OPTIONS, "condition": condition, "replicate": i, "found": hit,
                      "statistic": "median", "resamples": 50, "seconds": 1.0,
                      "run_config": RUN_FEATURES}  # fmt: skip
            (folder / f"{condition}-{i:03d}.json").write_text(json.dumps(record))
    write_report(tmp_path)
    return tmp_path / "report" / "calibration.json"


def config(**features):
    return {"features": {**RUN_FEATURES, **features}, "irl": {"method": "demonstration"}}


def test_a_calibrated_configuration_states_its_rates(report):
    note = calibration_note(config(), {"two_stage": {"plans": "continued"}}, report)
    assert note.startswith("Effect test calibrated with these options")
    assert "power 0.90 [0.55, 1.00] of 10 planted" in note
    assert "false-positive rate 0.10 [0.00, 0.45] of 10 null" in note


@pytest.mark.parametrize(
    "cfg, eval_cfg",
    [
        (config(c_p=2e4), {"two_stage": {"plans": "continued"}}),  # another c_p
        (config(), {"two_stage": {"plans": "cold"}}),  # other two-stage plans
        ({**config(), "irl": {"method": "optimum"}}, {"two_stage": {"plans": "continued"}}),
    ],
)
def test_other_options_are_not_calibrated_and_the_note_says_which_are(report, cfg, eval_cfg):
    note = calibration_note(cfg, eval_cfg, report)
    assert note.startswith("Effect test: not calibrated with these options")
    assert "c_p=300000" in note and "power 0.90" in note


def test_a_configuration_with_too_few_replicates_is_not_called_calibrated(tmp_path):
    folder = tmp_path / "replicates" / "few"
    folder.mkdir(parents=True)
    for condition in ("planted", "absent"):
        record = {"options": OPTIONS, "condition": condition, "replicate": 1, "found": True,
                  "statistic": "median", "resamples": 50, "run_config": RUN_FEATURES}  # fmt: skip
        (folder / f"{condition}-001.json").write_text(json.dumps(record))
    write_report(tmp_path)
    report = tmp_path / "report" / "calibration.json"
    note = calibration_note(config(), {"two_stage": {"plans": "continued"}}, report)
    assert note.startswith("Effect test: these options are measured on too few replicates")
    other = calibration_note(config(c_p=2e4), {"two_stage": {"plans": "continued"}}, report)
    assert other.endswith(
        "calibrated (docs/selfcheck/calibration, well-specified world): none yet."
    )


def test_without_a_report_nothing_is_claimed(tmp_path):
    note = calibration_note(config(), None, tmp_path / "missing.json")
    assert "not calibrated (no calibration report" in note
    assert CALIBRATION_REPORT.name == "calibration.json"
