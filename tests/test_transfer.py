"""The other dataset of a cross-dataset evaluation: its config, resolved against the run's."""

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from unpred.experiments.transfer import TransferConfig, data_overrides, transfer_dir
from unpred.schema import transfer_data_config
from unpred.utils.cli import CONF_DIR, to_plain
from unpred.utils.errors import ConfigError
from unpred.utils.options import build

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


def test_the_other_datasets_folder_is_a_key_of_its_own(tmp_path):
    """``transfer.root`` needs no ``+``; it is that dataset's data.root."""
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        cfg = compose(
            "evaluate",
            overrides=[f"run_dir={tmp_path}", "transfer.data=ngsim_i80", "transfer.root=/d"],
        )
    transfer = build(TransferConfig, to_plain(cfg.transfer), "transfer")
    i80 = transfer_data_config("ngsim_i80", data_overrides(transfer), RUN)
    assert i80["root"] == "/d"
    assert data_overrides(TransferConfig(data="highd")) == {}
