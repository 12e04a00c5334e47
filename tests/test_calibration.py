"""The calibration study's report (unpred.experiments.calibration_report): rates, exact
binomial intervals and the files, from replicate records written as the replicate job does."""

import json

import pytest

from unpred.experiments.calibration import (
    CalibrationConfig,
    configuration_name,
    replicate_path,
)
from unpred.experiments.calibration_report import rate, read_replicates, write_report
from unpred.utils.errors import ConfigError, DataError

OPTIONS = {
    "estimator": "demonstration",
    "z": "observed",
    "z_features": None,
    "z_shrink": "ratio",
    "placebo": "shuffled",
    "c_p": 3e5,
    "c_f": 3e5,
    "theta_pz": 3.0,
    "bootstrap": "linearised",
}


def write_replicates(folder, options, condition, found, lows=None):
    for i, hit in enumerate(found):
        path = folder / "replicates" / configuration_name(options) / f"{condition}-{i:03d}.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        record = {"options": options, "condition": condition, "replicate": i, "found": hit,
                  "statistic": "median", "resamples": 50, "seconds": 10.0}  # fmt: skip
        if lows is not None:
            record["ci_low_vs_baseline"], record["ci_low_vs_placebo"] = lows[i]
        path.write_text(json.dumps(record))


def test_exact_binomial_intervals():
    # Clopper-Pearson: 0 of 20 -> [0, 0.168]; 20 of 20 -> [0.832, 1]; 10 of 20 -> [0.272, 0.728]
    assert rate(0, 20)[1] == pytest.approx([0.0, 0.16843], abs=1e-4)
    assert rate(20, 20)[1] == pytest.approx([0.83157, 1.0], abs=1e-4)
    assert rate(10, 20) == (0.5, pytest.approx([0.27196, 0.72804], abs=1e-4))
    assert rate(0, 0) == (None, [None, None])


def test_report_counts_each_configuration_and_condition(tmp_path):
    other = {**OPTIONS, "estimator": "optimum"}
    write_replicates(tmp_path, OPTIONS, "planted", [True] * 17 + [False] * 3)
    write_replicates(tmp_path, OPTIONS, "absent", [True] + [False] * 19)
    write_replicates(tmp_path, other, "planted", [True, False])
    rows = {r["configuration"]: r for r in write_report(tmp_path)}
    ours = rows[configuration_name(OPTIONS)]
    assert (ours["n_planted"], ours["n_null"]) == (20, 20)
    assert ours["power"] == pytest.approx(0.85)
    assert ours["false_positive_rate"] == pytest.approx(0.05)
    assert ours["meets_targets"] and ours["options"] == OPTIONS
    theirs = rows[configuration_name(other)]
    assert theirs["power"] == 0.5 and theirs["false_positive_rate"] is None
    assert not theirs["meets_targets"] and not theirs["enough_replicates"]
    report = tmp_path / "report"
    assert json.loads((report / "calibration.json").read_text())[0]["n_planted"] in (20, 2)
    table = (report / "calibration.md").read_text()
    assert "0.85 [0.62, 0.97]" in table and "0.05 [0.00, 0.25]" in table and "commit" in table
    assert "| met |" in table and "too few replicates" in table
    assert (report / "calibration.png").read_bytes()[:4] == b"\x89PNG"


def test_configurations_differing_in_one_option_are_compared_on_shared_replicates(tmp_path):
    # the cold records predate the plans option: they count as plans=cold
    cold = dict(OPTIONS)
    continued = {**OPTIONS, "plans": "continued"}
    other = {**OPTIONS, "plans": "linearised", "estimator": "optimum"}  # differs in two
    write_replicates(tmp_path, cold, "planted", [True, True], [(0.05, 0.004), (0.03, 0.001)])
    write_replicates(tmp_path, cold, "absent", [False], [(0.02, -0.003)])
    lows = [(0.051, 0.005), (0.03, -0.0005), (0.02, -0.002)]
    write_replicates(tmp_path, continued, "planted", [True, False, True], lows)
    write_replicates(tmp_path, continued, "absent", [False], [(0.021, -0.001)])
    write_replicates(tmp_path, other, "planted", [True], [(0.0, 0.0)])
    write_report(tmp_path)
    (pair,) = json.loads((tmp_path / "report" / "agreement.json").read_text())
    assert pair["differs_in"] == "plans" and pair["n_matched"] == 3
    assert pair["verdicts_agree"] == 2
    assert pair["max_shift_ci_low_vs_baseline"] == pytest.approx(0.001)
    assert pair["max_shift_ci_low_vs_placebo"] == pytest.approx(0.002)
    assert "differs in" in (tmp_path / "report" / "calibration.md").read_text()


def test_no_replicates_or_a_bad_one_is_refused(tmp_path):
    with pytest.raises(DataError, match="no replicates"):
        read_replicates(tmp_path)
    bad = tmp_path / "replicates" / "x" / "planted-000.json"
    bad.parent.mkdir(parents=True)
    bad.write_text('{"found": true}')
    with pytest.raises(DataError, match="not a calibration replicate") as err:
        read_replicates(tmp_path)
    assert str(bad) in str(err.value)


def test_replicate_paths_separate_configurations_and_conditions(tmp_path):
    a = CalibrationConfig(run_dir=str(tmp_path), condition="absent", replicate=7)
    b = CalibrationConfig(
        run_dir=str(tmp_path), condition="absent", replicate=7, estimator="optimum"
    )
    assert replicate_path(a).name == "absent-007.json"
    assert replicate_path(a).parent != replicate_path(b).parent
    assert replicate_path(a).is_relative_to(tmp_path / "calibration" / "replicates")
    with pytest.raises(ConfigError, match="condition"):
        CalibrationConfig(run_dir=str(tmp_path), condition="maybe")
    with pytest.raises(ConfigError, match="estimator"):
        CalibrationConfig(run_dir=str(tmp_path), estimator="exact")
    refit = CalibrationConfig(run_dir=str(tmp_path), condition="absent", bootstrap="refit")
    assert replicate_path(refit).parent.name.endswith("_refit_continued")
    assert replicate_path(refit).parent != replicate_path(a).parent
    # continued two-stage plans by default; cold ones (the former way) keep the former name
    cold = CalibrationConfig(run_dir=str(tmp_path), condition="absent", plans="cold")
    assert replicate_path(a).parent.name == replicate_path(cold).parent.name + "_continued"
    with pytest.raises(ConfigError, match="plans"):
        CalibrationConfig(run_dir=str(tmp_path), plans="warm")
    with pytest.raises(ConfigError, match="refit needs estimator=demonstration"):
        CalibrationConfig(run_dir=str(tmp_path), bootstrap="refit", estimator="optimum")
