"""Building the option dataclasses from config mappings, with one message for a typo."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields
from typing import Any

import torch

from unpred.utils.errors import ConfigError


def known_keys(cls: type, values: Mapping[str, Any], where: str) -> dict[str, Any]:
    """``values`` as a dict, after checking every key is a field of dataclass ``cls``.

    Raises ConfigError naming the config section ``where`` and listing the known keys, so an
    override such as ``predictor.data.batchsize=64`` fails instead of silently doing nothing.
    """
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {unknown}; known: {sorted(known)}")
    return dict(values)


def resolve_device(name: str, where: str) -> torch.device:
    """The torch device for a config value ``cpu``, ``cuda[:i]`` or ``auto`` (cuda if present).

    ``where`` is the config key, named in the error when CUDA is asked for but absent.
    """
    name = str(name)
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"{where}={name!r}: CUDA is not available on this machine")
    return torch.device(name)
