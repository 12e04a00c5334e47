"""Atomic writes, fingerprints and safe loading of tensor artefacts."""

import pytest
import torch

from unpred.utils.artefacts import (
    atomic_write_text,
    fingerprint,
    load_tensors,
    save_tensors,
    stored_fingerprint,
)
from unpred.utils.errors import StaleArtefactError


def test_atomic_write_keeps_previous_file_when_writing_fails(tmp_path):
    path = tmp_path / "result.txt"
    atomic_write_text(path, "good")

    class Boom(Exception):
        pass

    def failing_save(*_args, **_kwargs):
        raise Boom

    with pytest.raises(Boom):
        from unpred.utils import artefacts

        artefacts._atomic_write(path, failing_save)
    assert path.read_text() == "good"
    assert [p.name for p in tmp_path.iterdir()] == ["result.txt"], "temporary file left behind"


def test_fingerprint_depends_on_config_and_file_bytes_not_path(tmp_path):
    a, b = tmp_path / "a.txt", tmp_path / "b.txt"
    a.write_text("same")
    b.write_text("same")
    assert fingerprint({"x": 1}, [a]) == fingerprint({"x": 1}, [b])
    assert fingerprint({"x": 1}, [a]) != fingerprint({"x": 2}, [a])
    assert fingerprint({"x": 1.0}, [a]) != fingerprint({"x": 1.0000001}, [a])
    b.write_text("other")
    assert fingerprint({"x": 1}, [a]) != fingerprint({"x": 1}, [b])
    assert fingerprint({"x": 1}, parents=["p"]) != fingerprint({"x": 1}, parents=["q"])


def test_tensors_round_trip_and_stale_detection(tmp_path):
    path = tmp_path / "t.pt"
    save_tensors(path, {"a": torch.arange(3.0)}, {"names": ["u", "v"]}, "fp1")
    tensors, meta, fp = load_tensors(path, "fp1")
    assert torch.equal(tensors["a"], torch.arange(3.0))
    assert meta == {"names": ["u", "v"]} and fp == "fp1"
    assert stored_fingerprint(path) == "fp1"
    assert stored_fingerprint(tmp_path / "missing.pt") is None
    with pytest.raises(StaleArtefactError, match="fingerprint"):
        load_tensors(path, "fp2")
