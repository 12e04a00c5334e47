"""The other dataset of a cross-dataset evaluation: its config, resolved against the run's."""

from pathlib import Path

import pytest

from unpred.experiments.transfer import transfer_dir
from unpred.schema import transfer_data_config
from unpred.utils.errors import ConfigError

RUN = {"paths": {"data_dir": "/store"}, "seed": 3, "data": {"name": "ngsim_us101"}}


def test_a_data_config_resolves_against_the_run_and_takes_overrides():
    data = transfer_data_config("synthetic", {"generator": {"seed": 1}}, RUN)
    assert data["name"] == "synthetic" and data["generator"]["seed"] == 1
    assert data["root"] == "/store/synthetic/seed1_effectTrue"
    # Without overrides the run's seed reaches the generator through ${seed}.
    assert transfer_data_config("synthetic", None, RUN)["generator"]["seed"] == 3
    i80 = transfer_data_config("ngsim_i80", {"root": "/data/i80"}, RUN)
    assert i80["root"] == "/data/i80" and i80["reader"] == "ngsim"


def test_an_unknown_data_config_is_refused_with_the_known_ones():
    with pytest.raises(ConfigError, match=r"transfer.data='nope'.*ngsim_i80"):
        transfer_data_config("nope", None, RUN)


def test_overrides_are_checked_against_the_data_configs_schema():
    with pytest.raises(ConfigError, match=r"transfer.overrides.roott"):
        transfer_data_config("ngsim_i80", {"roott": "/data/i80"}, RUN)
    with pytest.raises(ConfigError, match=r"transfer.overrides.generator.duration_s"):
        transfer_data_config("synthetic", {"generator": {"duration_s": "long"}}, RUN)
    with pytest.raises(ConfigError, match=r"\+transfer.overrides.root="):
        transfer_data_config("highd", None, RUN)


def test_results_go_under_the_dataset_and_its_fingerprint():
    out = transfer_dir(Path("/runs/a"), {"name": "highd"}, "0123456789abcdef")
    assert out == Path("/runs/a/transfer/highd-01234567")
