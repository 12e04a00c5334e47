"""Option dataclasses from config mappings, checked against the dataclass as a schema.

Commands compose their config against the schemas registered in :mod:`unpred.schema`, so a
typo or a wrong type fails before any stage runs. :func:`build` is the same check for the
mappings that reach a module another way (a run folder's saved config, a test, a script).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import is_dataclass
from typing import Any, TypeVar

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from unpred.utils.errors import ConfigError

T = TypeVar("T")


def build(cls: type[T], values: Mapping[str, Any] | T | None, where: str) -> T:
    """An instance of dataclass ``cls`` from ``values`` (a mapping, an instance, or None).

    Missing keys take the dataclass defaults; nested dataclasses are built too. An unknown
    key, a value of the wrong type or a missing required key raises :class:`ConfigError`
    naming ``where`` and the key (e.g. ``planner.max_itr``).
    """
    if isinstance(values, cls):
        return values
    if not is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    if values is not None and not isinstance(values, Mapping | DictConfig):
        raise ConfigError(f"{where}: expected a mapping of {cls.__name__} keys, got {values!r}")
    try:
        merged = OmegaConf.merge(OmegaConf.structured(cls), values or {})
        return OmegaConf.to_object(merged)  # type: ignore[return-value]
    except OmegaConfBaseException as err:
        key = getattr(err, "full_key", None) or getattr(err, "key", None)
        name = f"{where}.{key}" if key else where
        detail = str(err).splitlines()[0]
        raise ConfigError(f"{name}: {detail}") from None
