"""Write the synthetic NGSIM-format world into a folder.

    python -m unpred.data.synthetic out=DIR [seed=0] [duration_s=180] [planted_effect=false] \\
        [periods=[t0,t1,t2]]

The keys and their defaults are :class:`SyntheticWorldConfig` (``--cfg job`` prints them);
every other knob of the world keeps its default of :class:`SyntheticConfig`. Hydra's own files
(``.hydra/``, the log) go into ``out`` beside the world (conf/synthetic_world.yaml). Exit
status 0, or 2 on bad input (one line on stderr naming the key).
"""

from __future__ import annotations

import dataclasses
import logging
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import hydra
from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig

from unpred.data.synthetic.parameters import SyntheticConfig
from unpred.data.synthetic.world import generate_world
from unpred.utils.cli import CONF_DIR, exits_cleanly, to_plain
from unpred.utils.hydra_app import run_app
from unpred.utils.options import build

log = logging.getLogger("unpred.data.synthetic")

CONFIG_NAME = "synthetic_world"
"""The command's config, conf/synthetic_world.yaml."""

DEFAULTS = SyntheticConfig()


@dataclass
class SyntheticWorldConfig:
    """The keys of ``python -m unpred.data.synthetic`` (its config's schema)."""

    out: str = MISSING  # folder to write the files into
    seed: int = DEFAULTS.seed  # one seed for the whole world
    duration_s: float = DEFAULTS.duration_s  # recorded seconds per period
    planted_effect: bool = DEFAULTS.planted_effect  # false: erratic drivers like any other
    periods: list[str] = field(default_factory=lambda: list(DEFAULTS.periods))  # to write


ConfigStore.instance().store(name=f"{CONFIG_NAME}_schema", node=SyntheticWorldConfig)


def write_world(options: SyntheticWorldConfig) -> dict[str, Path]:
    """Generate the world the command line asks for; the paths written (see
    :func:`generate_world`). A value the generator cannot work with or an unknown period
    raises ConfigError (SyntheticConfig checks its values when built)."""
    config = dataclasses.replace(
        DEFAULTS,
        seed=options.seed,
        duration_s=options.duration_s,
        planted_effect=options.planted_effect,
    )
    started = time.perf_counter()
    paths = generate_world(options.out, config, periods=options.periods)
    log.info("wrote %d files in %.1f s", len(paths), time.perf_counter() - started)
    return paths


@hydra.main(config_path=CONF_DIR, config_name=CONFIG_NAME, version_base="1.3")
@exits_cleanly
def main(cfg: DictConfig) -> None:
    """The command: exits 0, or 2 with a one-line error on stderr for a value that cannot work."""
    write_world(build(SyntheticWorldConfig, to_plain(cfg), CONFIG_NAME))


if __name__ == "__main__":
    sys.exit(run_app(main))
