"""Cross-dataset generalisation: the rewards of a training run evaluated on another dataset.

theta (and the feature normalisers) are learned on the run's dataset; the predictor that
gives z is the run's too. The other dataset is prepared as usual, its z computed with that
predictor, and its lane changes planned under every learned reward, in the run folder::

    run_dir/transfer/<dataset>-<fingerprint[:8]>/
      z/, plans/          as in the run folder, for the other dataset
      results/            table_{split}.{md,csv}, paired_{split}.{md,csv}: the same format

Configured by ``transfer`` in conf/evaluate.yaml: ``data`` names a config of conf/data/,
``overrides`` changes its keys (a dict merged over it), ``splits`` the splits to tabulate.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from unpred.cli import CONF_DIR
from unpred.errors import ConfigError


def transfer_data_config(
    name: str, overrides: dict[str, Any] | None, run_cfg: dict[str, Any]
) -> dict[str, Any]:
    """conf/data/<name>.yaml with ``overrides`` merged in, resolved against the run's config.

    Interpolations such as ``${paths.data_dir}`` and ``${seed}`` take the training run's
    values; ``${data.*}`` refers to the new data config itself.
    """
    path = Path(CONF_DIR) / "data" / f"{name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in path.parent.glob("*.yaml"))
        raise ConfigError(f"transfer.data={name!r}: no such data config (have {known})")
    data = OmegaConf.merge(OmegaConf.load(path), OmegaConf.create(overrides or {}))
    context = OmegaConf.create({k: v for k, v in run_cfg.items() if k != "data"})
    context.data = data
    resolved = OmegaConf.to_container(context, resolve=True)
    return resolved["data"]  # type: ignore[index,return-value]


def transfer_dir(run_dir: Path, data_cfg: dict[str, Any], fingerprint: str) -> Path:
    """Where the run's rewards on one prepared dataset are kept."""
    return Path(run_dir) / "transfer" / f"{data_cfg['name']}-{fingerprint[:8]}"
