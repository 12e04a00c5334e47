"""Errors that reach the user with a message naming what is wrong and where."""

from __future__ import annotations

from pathlib import Path


class UnpredError(Exception):
    """Base class: the entry points turn these into a one-line message and exit code 2."""


class DataError(UnpredError):
    """Bad input data, located by file, row (1-based, as a text editor counts) and column."""

    def __init__(
        self,
        message: str,
        *,
        file: str | Path | None = None,
        row: int | None = None,
        column: str | None = None,
    ) -> None:
        self.file = None if file is None else str(file)
        self.row = row
        self.column = column
        self.reason = message
        where = []
        if self.file is not None:
            where.append(self.file)
        if row is not None:
            where.append(f"row {row}")
        if column is not None:
            where.append(f"column {column!r}")
        super().__init__(f"{', '.join(where)}: {message}" if where else message)


class StaleArtefactError(UnpredError):
    """A saved artefact was made from other inputs or another config than the ones asked for."""


class ConfigError(UnpredError):
    """A config value that cannot work (unknown option, wrong shape, missing path)."""
