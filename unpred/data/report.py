"""Counts of what each data stage kept, dropped and repaired, saved as JSON."""

from __future__ import annotations

import json
import logging
from collections import defaultdict
from pathlib import Path

from unpred.utils.artefacts import atomic_write_text

log = logging.getLogger(__name__)


class DataReport:
    """Nested counters ``stage -> key -> int``; stages keep the order they were first used in.

    >>> report = DataReport()
    >>> report.count("read", "rows", 10)
    >>> report.counts["read"]["rows"]
    10
    """

    def __init__(self) -> None:
        self.counts: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))

    def count(self, stage: str, key: str, n: int = 1) -> None:
        self.counts[stage][key] += int(n)

    def get(self, stage: str, key: str) -> int:
        return self.counts.get(stage, {}).get(key, 0)

    def merge(self, other: DataReport) -> None:
        for stage, keys in other.counts.items():
            for key, n in keys.items():
                self.count(stage, key, n)

    def to_dict(self) -> dict[str, dict[str, int]]:
        return {stage: dict(keys) for stage, keys in self.counts.items()}

    def save(self, path: str | Path) -> None:
        atomic_write_text(path, json.dumps(self.to_dict(), indent=2) + "\n")

    def log_summary(self) -> None:
        for stage, keys in self.counts.items():
            log.info("%s: %s", stage, ", ".join(f"{k}={v}" for k, v in keys.items()))
