"""Helpers for the tests of the Hydra commands: run one in-process or as a child ``python``,
and the checks every command's tests make of its bad input and of ``--cfg job``."""

import os
import subprocess
import sys
from collections.abc import Callable, Iterable
from pathlib import Path

from unpred.utils.hydra_app import run_app

REPO = Path(__file__).resolve().parent.parent
QUIET = ("hydra/job_logging=none", "hydra/hydra_logging=none")
"""Hydra leaves the test process's logging alone."""

SWEPT = {
    "features.t_p",
    "features.t_f",
    "features.c",
    "features.c_p",
    "features.c_f",
    "preprocess.smoothing_s",
}
"""The keys each hparams_search config sweeps (conf/hparams_search/)."""


def run_in_process(main: Callable[[], None], tmp_path: Path, *overrides: str) -> int:
    """Exit status of the Hydra app ``main`` given ``overrides``, run in this process (Hydra's
    own files in tmp_path/hydra)."""
    return run_app(main, [*overrides, f"hydra.run.dir={tmp_path / 'hydra'}", *QUIET])


def run_python(*args: str, cwd: Path = REPO, timeout: float = 300) -> subprocess.CompletedProcess:
    """``python ARGS`` as a child process in ``cwd``, one thread, importing this checkout's
    ``unpred``; its output captured as text."""
    return subprocess.run(
        [sys.executable, *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={
            **os.environ,
            "OMP_NUM_THREADS": "1",
            "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
        },
    )


def assert_python_m_refuses_a_typo(module: str, overrides: Iterable[str], tmp_path, error: str):
    """``python -m MODULE OVERRIDES`` run in the empty tmp_path exits 2 with the one line
    ``error`` on stderr and writes nothing there."""
    result = run_python("-m", module, *overrides, cwd=tmp_path)
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip().splitlines() == [error]
    assert not any(tmp_path.iterdir()), "nothing written into the current folder"


def assert_bad_input_names_the_key(command: Callable[..., int], tmp_path, capsys, cases):
    """Each ``(overrides, named)`` of ``cases``: ``command(tmp_path, *overrides)`` exits 2 with
    one line on stderr that contains ``named``."""
    for overrides, named in cases:
        assert command(tmp_path, *overrides) == 2, overrides
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and named in err[0], (overrides, err)


def assert_cfg_job_shows_every_key(command: Callable[..., int], tmp_path, capsys, schema: type):
    """``command(tmp_path, "--cfg", "job")`` exits 0 and prints every field of the dataclass
    ``schema``."""
    assert command(tmp_path, "--cfg", "job") == 0
    shown = capsys.readouterr().out
    assert all(f"{key}:" in shown for key in schema.__dataclass_fields__)
