"""A stage's cache: reuse a run-folder artefact whose fingerprint matches, else recompute.

Every stage saves its outputs with the fingerprint of its config and of its parents'
fingerprints (unpred.utils.artefacts), so a rerun of the same run folder reuses what is still valid
and recomputes exactly the stages downstream of a change. Each decision is logged and
collected in ``STAGE_LOG`` for the end-of-run summary.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path
from typing import Any

from unpred.utils.artefacts import atomic_write_text

log = logging.getLogger("unpred.pipeline")

STAGE_LOG: list[tuple[str, str, str, float]] = []
"""(stage, "reused" | "computed", where, seconds) for every stage decision of this process;
seconds is the time since the previous decision (or since :func:`start_clock`)."""

_last = [time.perf_counter()]


def start_clock() -> None:
    """Start timing the next stage now (call at the start of a job)."""
    _last[0] = time.perf_counter()


def record(stage: str, action: str, where: str | Path) -> None:
    now = time.perf_counter()
    STAGE_LOG.append((stage, action, str(where), now - _last[0]))
    _last[0] = now
    log.info("%s: %s in %.1f s (%s)", stage, action, STAGE_LOG[-1][3], where)


def read_json_artefact(path: Path, fingerprint: str) -> dict[str, Any] | None:
    """The JSON artefact at ``path`` if it exists and carries ``fingerprint``, else None."""
    if not path.is_file():
        return None
    try:
        payload = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    return payload if payload.get("fingerprint") == fingerprint else None


def write_json_artefact(path: Path, fingerprint: str, payload: dict[str, Any]) -> None:
    atomic_write_text(path, json.dumps({"fingerprint": fingerprint, **payload}, indent=2) + "\n")


def update_metrics(run_dir: Path, metrics: dict[str, float]) -> dict[str, float]:
    """Merge ``metrics`` into ``run_dir/metrics.json`` (what sweeps aggregate); return all."""
    path = Path(run_dir) / "metrics.json"
    current = json.loads(path.read_text()) if path.is_file() else {}
    current.update(metrics)
    atomic_write_text(path, json.dumps(current, indent=2, sort_keys=True) + "\n")
    return current
