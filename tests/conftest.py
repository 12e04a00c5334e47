"""Shared test settings: one torch thread (the CI box has 2 cores) and float64 where asked."""

import os
from pathlib import Path

import pytest
import torch

import unpred.schema  # noqa: F401  (registers the config schemas before any test composes)

torch.set_num_threads(1)
os.environ.setdefault("OMP_NUM_THREADS", "1")

FIXTURES = Path(__file__).parent / "fixtures"


@pytest.fixture
def fixtures_dir() -> Path:
    return FIXTURES
