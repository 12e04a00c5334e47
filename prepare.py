"""Prepare a dataset alone: read -> smooth -> lane changes -> scenarios per split, cached.

    python prepare.py                                 # the embedded synthetic world
    python prepare.py data=ngsim_us101 data.root=/path/to/us101

The outputs go to ``<cache_dir>/<fingerprint>/`` (:mod:`unpred.data.prepare`), where
train.py finds them. The config's schema is :class:`unpred.schema.PrepareConfig`.
"""

import logging
import sys

import hydra
from omegaconf import DictConfig

from unpred.data.prepare import prepare
from unpred.data.splits import SPLITS
from unpred.schema import check
from unpred.utils.cli import CONF_DIR, exits_cleanly, to_plain
from unpred.utils.hydra_app import run_app

log = logging.getLogger("unpred")


@hydra.main(config_path=CONF_DIR, config_name="prepare", version_base="1.3")
@exits_cleanly
def main(cfg: DictConfig) -> None:
    check(cfg)
    prepared = prepare(to_plain(cfg.data), to_plain(cfg.preprocess), cfg.cache_dir, force=cfg.force)
    counts = prepared.report().get("scenarios", {})
    log.info(
        "scenarios in %s: %s",
        prepared.out_dir,
        ", ".join(f"{split}={counts.get(split, 0)}" for split in SPLITS),
    )


if __name__ == "__main__":
    sys.exit(run_app(main))
