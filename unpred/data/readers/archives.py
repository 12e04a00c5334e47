"""Trajectory files as they are downloaded: plain text, gzip-compressed, or inside a zip.

The US DOT NGSIM downloads come as ``.zip`` archives (one or more trajectory ``.txt``/``.csv``
files next to documentation) or ``.gz`` files. :func:`open_source` names the text file to read;
:meth:`TextSource.open` streams its bytes without unpacking anything to disk, so pandas can parse
it in chunks as it parses a plain file.

Which member of a zip is read:
- the one named by ``member`` (its full name in the archive, or its file name), if given;
- else the only ``.txt``/``.csv`` file of the archive;
- else the one whose name without suffix is the archive's (``X.zip`` -> ``.../X.txt``);
- else a :class:`DataError` listing the candidates.
"""

from __future__ import annotations

import gzip
import zipfile
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import IO, Literal

from unpred.utils.errors import ConfigError, DataError

TEXT_SUFFIXES = (".txt", ".csv")
"""Suffixes of the trajectory files looked for inside a zip archive."""

READ_ERRORS = (OSError, EOFError, zipfile.BadZipFile, zlib.error)
"""What a damaged archive raises while it is being read (gzip.BadGzipFile is an OSError)."""

LISTED_NAMES = 20
"""Most member names a message lists (a download can also hold hundreds of images)."""


@dataclass(frozen=True)
class TextSource:
    """One text file to read: ``path`` itself, its gzip content, or one member of a zip."""

    path: Path
    compression: Literal["none", "gzip", "zip"] = "none"
    member: str | None = None  # the member's full name inside the zip archive

    @property
    def name(self) -> str:
        """How messages call it: the path, or ``archive.zip/member``."""
        return str(self.path) if self.member is None else f"{self.path}/{self.member}"

    @property
    def file_name(self) -> str:
        """The text file's own name, without folders (``.gz`` removed)."""
        if self.member is not None:
            return PurePosixPath(self.member).name
        if self.compression == "gzip":
            return self.path.name[: -len(".gz")]
        return self.path.name

    @contextmanager
    def open(self) -> Iterator[IO[bytes]]:
        """The uncompressed bytes, as a binary stream."""
        if self.compression == "gzip":
            with gzip.open(self.path, "rb") as stream:
                yield stream
        elif self.compression == "zip":
            with zipfile.ZipFile(self.path) as archive, archive.open(str(self.member)) as stream:
                yield stream
        else:
            with self.path.open("rb") as stream:
                yield stream


def open_source(path: Path, member: str | None = None) -> TextSource:
    """The text file that ``path`` stands for (see the module doc); ``path`` must be a file.

    Raises:
        DataError: a damaged archive, or a zip without a clear trajectory file.
        ConfigError: ``member`` given for a file that is not a zip archive.
    """
    suffix = path.suffix.lower()
    if suffix != ".zip":
        if member is not None:
            raise ConfigError(
                f"member={member!r} picks a file inside a .zip archive; {path} is not one"
            )
        return TextSource(path, "gzip" if suffix == ".gz" else "none")
    try:
        with zipfile.ZipFile(path) as archive:
            names = [i.filename for i in archive.infolist() if not i.is_dir()]
    except zipfile.BadZipFile as err:
        raise DataError(f"not a readable zip archive ({err})", file=path) from err
    return TextSource(path, "zip", _pick_member(path, names, member))


def is_number(token: str) -> bool:
    """Whether ``token`` of a trajectory text file reads as a number (a headerless line is all
    numbers)."""
    try:
        float(token)
    except ValueError:
        return False
    return True


def _pick_member(path: Path, names: list[str], member: str | None) -> str:
    """The member of the zip at ``path`` to read, among its file ``names``."""
    if member is not None:
        chosen = [n for n in names if n == member] or [
            n for n in names if PurePosixPath(n).name == member
        ]
        if len(chosen) == 1:
            return chosen[0]
        what = "no file" if not chosen else f"{len(chosen)} files"
        raise DataError(
            f"member {member!r}: the archive holds {what} of that name; it holds {_listing(names)}",
            file=path,
        )
    candidates = [n for n in names if _is_trajectory_file(n)]
    if len(candidates) == 1:
        return candidates[0]
    if not candidates:
        raise DataError(
            f"the archive holds no {' or '.join(TEXT_SUFFIXES)} file; it holds {_listing(names)}",
            file=path,
        )
    stem = path.stem.lower()
    matching = [n for n in candidates if PurePosixPath(n).stem.lower() == stem]
    if len(matching) == 1:
        return matching[0]
    raise DataError(
        f"the archive holds {len(candidates)} trajectory files {_listing(candidates)} and none "
        f"is named like the archive ({path.stem}.txt or .csv): name the one to read with the "
        "period's `member` key",
        file=path,
    )


def _is_trajectory_file(name: str) -> bool:
    """A ``.txt``/``.csv`` member that is not macOS metadata (``__MACOSX/``, ``._name``)."""
    pure = PurePosixPath(name)
    if (pure.parts and pure.parts[0] == "__MACOSX") or pure.name.startswith("._"):
        return False
    return pure.suffix.lower() in TEXT_SUFFIXES


def _listing(names: list[str]) -> str:
    """``names`` as a list for a message, cut after :data:`LISTED_NAMES` of them."""
    if len(names) <= LISTED_NAMES:
        return str(names)
    return f"{names[:LISTED_NAMES]} and {len(names) - LISTED_NAMES} more"
