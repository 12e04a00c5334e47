"""Loading predictor checkpoints safely and checking that they fit the config.

A Lightning checkpoint of :class:`LitPredictor` holds only tensors and plain types (the
hyperparameters are dicts of numbers and strings), so it is read with ``weights_only=True``:
no code is unpickled. The grid and the sampling (history, rate, horizon, cells, history
reference) decide what the network's inputs mean; a checkpoint whose values differ from the
config is refused with both values named, rather than silently fed other inputs.
"""

from __future__ import annotations

import logging
import pickle
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from unpred.predictor.lit import LitPredictor
from unpred.predictor.samples import SamplingConfig
from unpred.utils.errors import ConfigError
from unpred.utils.options import build

log = logging.getLogger(__name__)


def load_predictor(path: str | Path, map_location: str | torch.device = "cpu") -> LitPredictor:
    """Load a :class:`LitPredictor` from ``path`` (weights only), in eval mode."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"predictor.checkpoint={str(path)!r}: no such file")
    try:
        lit = LitPredictor.load_from_checkpoint(path, map_location=map_location, weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, KeyError, EOFError, ValueError) as err:
        # torch's own message for a file it cannot read suggests weights_only=False, which
        # would run whatever code the file holds: name the file and what it should be instead.
        raise ConfigError(
            f"predictor.checkpoint={str(path)!r}: not a predictor checkpoint (a Lightning "
            f".ckpt written by train.py, {type(err).__name__})"
        ) from None
    lit.eval()
    return lit


def check_compatible(
    lit: LitPredictor, sampling: Mapping[str, Any], model: Mapping[str, Any], source: str
) -> None:
    """Raise :class:`ConfigError` where the checkpoint's sampling or grid differs from the config.

    ``sampling`` and ``model`` are the config's ``predictor.sampling`` and ``predictor.model``;
    only the model keys that fix the input/output meaning (grid, horizon, manoeuvres) are
    compared, so layer sizes need not be repeated to reuse a checkpoint.
    """
    wanted = build(SamplingConfig, sampling, "predictor.sampling").to_dict()
    stored = lit.sampling.to_dict()
    for key, value in wanted.items():
        if stored[key] != value:
            raise ConfigError(
                f"{source}: checkpoint has sampling.{key}={stored[key]!r}, "
                f"config has predictor.sampling.{key}={value!r}"
            )
    stored_model = lit.model_config.to_dict()
    for key in ("grid_lanes", "grid_cells", "future_len", "use_maneuvers"):
        if key in model and stored_model[key] != model[key]:
            raise ConfigError(
                f"{source}: checkpoint has model.{key}={stored_model[key]!r}, "
                f"config has predictor.model.{key}={model[key]!r}"
            )


def load_compatible(
    path: str | Path,
    sampling: Mapping[str, Any],
    model: Mapping[str, Any],
    map_location: str | torch.device = "cpu",
) -> LitPredictor:
    """:func:`load_predictor` then :func:`check_compatible`."""
    lit = load_predictor(path, map_location)
    check_compatible(lit, sampling, model, f"predictor.checkpoint={str(path)!r}")
    return lit
