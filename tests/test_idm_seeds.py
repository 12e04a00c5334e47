"""The IDM known-answer check over world seeds (unpred.experiments.idm_seeds): its counting
rule and command on small metrics files (the worlds themselves are experiments,
docs/selfcheck.md)."""

import json

from app_helpers import (
    assert_bad_input_names_the_key,
    assert_cfg_job_shows_every_key,
    run_in_process,
)

from unpred.experiments.idm_seeds import IdmSeedsConfig, main

BEFORE = "unpredictability_before_start"


def world(runs_dir, seed, effect, lows):
    """An evaluated run folder whose median two-stage intervals of (a, b) have lower end
    lows[(a, b)] (upper end 0.01)."""
    folder = runs_dir / f"known_answer_seed{seed}_effect{effect}"
    folder.mkdir(parents=True)
    metrics = {}
    for (a, b), low in lows.items():
        stem = f"test/two_stage_median/{a}_vs_{b}"
        metrics.update({f"{stem}/point": low / 2 + 0.005, f"{stem}/ci_low": low,
                        f"{stem}/ci_high": 0.01, f"{stem}/share_positive": 0.9,
                        f"{stem}/n_resamples": 50.0})  # fmt: skip
    (folder / "metrics.json").write_text(json.dumps(metrics))


def lows(vs_baseline, vs_placebo, before=(-0.001, -0.001), labels=0.002):
    return {
        ("baseline", "unpredictability"): vs_baseline,
        ("placebo_shuffled", "unpredictability"): vs_placebo,
        ("baseline", BEFORE): before[0],
        ("placebo_shuffled", BEFORE): before[1],
        ("baseline", "labels"): labels,
    }


def command(tmp_path, *overrides):
    return run_in_process(main, tmp_path, *overrides)


def report(tmp_path):
    return {r["model"]: r for r in json.loads((tmp_path / "out" / "idm_seeds.json").read_text())}


def test_four_of_five_with_the_effect_and_one_without_meet_the_targets(tmp_path):
    runs = tmp_path / "runs"
    found = lows(0.001, 0.002)
    for seed in range(5):
        world(runs, seed, True, found if seed < 4 else lows(0.001, -0.002))
        world(runs, seed, False, found if seed == 0 else lows(-0.001, -0.002, labels=-0.003))
    assert command(tmp_path, f"runs_dir={runs}", f"out_dir={tmp_path / 'out'}") == 0
    rows = report(tmp_path)
    aware = rows["unpredictability"]
    assert (aware["found_with"], aware["n_seeds"], aware["found_without"]) == (4, 5, 1)
    assert aware["meets_targets"] and aware["share_with"] == 0.8
    assert aware["share_with_ci"][0] < 0.8 < aware["share_with_ci"][1]
    # The before-start z never beats the baseline here; labels is compared with it only.
    assert rows[BEFORE]["found_with"] == 0 and not rows[BEFORE]["meets_targets"]
    assert rows["labels"]["against"] == ["baseline"] and rows["labels"]["found_with"] == 5
    assert rows["labels"]["found_without"] == 1
    table = (tmp_path / "out" / "idm_seeds.md").read_text()
    assert "| unpredictability | baseline, placebo_shuffled | 4 / 5" in table


def test_beating_the_baseline_alone_is_not_found_and_three_of_five_miss_the_target(tmp_path):
    runs = tmp_path / "runs"
    for seed in range(5):
        # Seeds 3 and 4 beat the baseline but not the placebo: the features' flexibility.
        world(runs, seed, True, lows(0.001, 0.002 if seed < 3 else -0.0001))
        world(runs, seed, False, lows(-0.001, -0.001))
    assert command(tmp_path, f"runs_dir={runs}", f"out_dir={tmp_path / 'out'}") == 1
    aware = report(tmp_path)["unpredictability"]
    assert (aware["found_with"], aware["found_without"]) == (3, 0)
    assert [s["on"]["found"] for s in aware["seeds"]] == [True, True, True, False, False]


def test_a_seed_without_both_worlds_is_skipped_and_none_is_bad_input(tmp_path, capsys):
    runs = tmp_path / "runs"
    for seed in range(2):
        world(runs, seed, True, lows(0.001, 0.002))
    world(runs, 0, False, lows(-0.001, -0.001))
    out = f"out_dir={tmp_path / 'out'}"
    assert command(tmp_path, f"runs_dir={runs}", out) == 0
    assert report(tmp_path)["unpredictability"]["n_seeds"] == 1
    assert_bad_input_names_the_key(
        command,
        tmp_path,
        capsys,
        [
            ([f"runs_dir={tmp_path / 'nothing'}", out], "no seed with both worlds"),
            ([f"runs_dir={runs}", out, "models=[]"], "models"),
            ([f"runs_dir={runs}", out, "seeds=[a]"], "seeds"),
        ],
    )


def test_cfg_job_shows_every_key(tmp_path, capsys):
    assert_cfg_job_shows_every_key(command, tmp_path, capsys, IdmSeedsConfig)


def test_another_run_name_pattern_and_a_bad_one(tmp_path, capsys):
    runs = tmp_path / "runs"
    for effect in (True, False):
        world(runs, 7, effect, lows(0.001, 0.002) if effect else lows(-0.001, -0.001))
    for effect in (True, False):
        (runs / f"known_answer_seed7_effect{effect}").rename(runs / f"w7_{effect}_copy")
    out = f"out_dir={tmp_path / 'out'}"
    pattern = "run_name='w{seed}_{effect}_copy'"  # quoted: braces are Hydra syntax
    assert command(tmp_path, f"runs_dir={runs}", out, "seeds=[7]", pattern) == 0
    assert report(tmp_path)["unpredictability"]["found_with"] == 1
    assert "\"run_name='w{seed}_{effect}_copy'\"" in (tmp_path / "out" / "idm_seeds.md").read_text()
    assert_bad_input_names_the_key(
        command, tmp_path, capsys, [([f"runs_dir={runs}", out, "run_name='w{lane}'"], "run_name")]
    )
