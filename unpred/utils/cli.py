"""Shared plumbing of the command-line entry points."""

from __future__ import annotations

import functools
import logging
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from omegaconf import DictConfig, OmegaConf

from unpred.utils.errors import UnpredError

CONF_DIR = str(Path(__file__).resolve().parents[2] / "conf")
"""The Hydra config tree at the top of the repository."""

log = logging.getLogger("unpred")
F = TypeVar("F", bound=Callable[..., Any])


def exits_cleanly(fn: F) -> F:
    """Turn an :class:`UnpredError` into one line on stderr and exit status 2, no traceback."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except UnpredError as err:
            log.error("%s", err)
            print(f"error: {err}", file=sys.stderr)
            sys.exit(2)

    return wrapper  # type: ignore[return-value]


def to_plain(cfg: DictConfig | dict) -> dict:
    """A resolved plain-dict copy of a config node (for fingerprints and JSON)."""
    if isinstance(cfg, DictConfig):
        return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]
    return dict(cfg)
