"""The torch device a config value names."""

from __future__ import annotations

import torch

from unpred.utils.errors import ConfigError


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
