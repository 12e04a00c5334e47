"""Saving and loading artefacts: atomically, with a fingerprint of what they were made from.

Every stage writes its output through these helpers, so that
- a killed run never leaves a half-written file where a good one was (write to a temporary
  file in the same folder, then ``os.replace``), and
- a later stage can tell a stale artefact from a valid one: the file stores the fingerprint
  of the config and input files it came from, and :func:`load_tensors` refuses a mismatch.

Tensor artefacts are plain ``torch.save`` dictionaries of tensors, strings and numbers, so
they load with ``torch.load(weights_only=True)``: no code is unpickled.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import torch

from unpred.utils.errors import StaleArtefactError

FORMAT_VERSION = 1


def _atomic_write(path: str | Path, write) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as handle:
            write(handle)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    _atomic_write(path, lambda handle: handle.write(data))


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def file_digest(path: str | Path, chunk: int = 1 << 20) -> str:
    """sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        while block := handle.read(chunk):
            digest.update(block)
    return digest.hexdigest()


def _canonical(obj: Any) -> Any:
    if isinstance(obj, Mapping):
        return {str(k): _canonical(v) for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))}
    if isinstance(obj, (list, tuple)):
        return [_canonical(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, float):
        return repr(obj)
    return obj


def fingerprint(config: Any, files: Iterable[str | Path] = (), parents: Iterable[str] = ()) -> str:
    """Hash of a config (JSON-able), the bytes of input files, and parent fingerprints.

    File paths do not enter the hash, only their contents, so moving a dataset folder does not
    invalidate what was computed from it.
    """
    digest = hashlib.sha256()
    digest.update(json.dumps(_canonical(config), sort_keys=True).encode())
    for path in sorted(str(p) for p in files):
        digest.update(file_digest(path).encode())
    for parent in parents:
        digest.update(parent.encode())
    return digest.hexdigest()[:20]


def save_tensors(
    path: str | Path,
    tensors: Mapping[str, torch.Tensor],
    meta: Mapping[str, Any],
    fingerprint: str,
) -> None:
    """Write tensors plus JSON-able metadata atomically; ``meta`` must hold only plain types."""
    payload = {
        "format_version": FORMAT_VERSION,
        "fingerprint": fingerprint,
        "meta": json.loads(json.dumps(_canonical(meta))),
        "tensors": {k: v.detach().cpu().contiguous() for k, v in tensors.items()},
    }

    def write(handle):
        torch.save(payload, handle)

    _atomic_write(path, write)


def load_tensors(
    path: str | Path, expected_fingerprint: str | None = None
) -> tuple[dict[str, torch.Tensor], dict[str, Any], str]:
    """Load what :func:`save_tensors` wrote; raise :class:`StaleArtefactError` on a mismatch.

    Returns ``(tensors, meta, fingerprint)``.
    """
    payload = torch.load(path, map_location="cpu", weights_only=True)
    stored = payload.get("fingerprint")
    if expected_fingerprint is not None and stored != expected_fingerprint:
        raise StaleArtefactError(
            f"{path}: made from other inputs or config (fingerprint {stored}, "
            f"expected {expected_fingerprint}); recompute it"
        )
    return payload["tensors"], payload["meta"], stored


def stored_fingerprint(path: str | Path) -> str | None:
    """The fingerprint stored in an artefact, or None when the file is missing or unreadable."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True).get("fingerprint")
    except (OSError, RuntimeError, EOFError, AttributeError, KeyError):
        return None
