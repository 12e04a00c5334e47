"""Running a ``@hydra.main`` app so that a command line that does not compose is bad input.

Hydra reports a config that does not compose (an unknown key, a value of the wrong type, a
value left ``???`` that the output folder needs, an override it cannot parse) on several lines
and exits with status 1, the status a failed known-answer check has. :func:`run_app` turns it
into one line on stderr naming the key and exit status 2, as
:func:`unpred.utils.cli.exits_cleanly` does for the app's own bad input, and returns the
app's exit status, so that tests can run an app in-process on a command line of their own.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

from hydra.errors import CompactHydraException
from omegaconf.errors import OmegaConfBaseException

FULL_ERROR = "HYDRA_FULL_ERROR"
"""Set, Hydra raises a composition error instead of printing it and exiting with status 1."""

BAD_INPUT = 2
"""The exit status of bad input, in every app."""


def run_app(app: Callable[[], Any], argv: Sequence[str] | None = None) -> int:
    """The exit status of a ``@hydra.main`` function run on the command line ``argv``.

    ``argv`` defaults to the process's own (``sys.argv[1:]``); Hydra reads the command line
    from ``sys.argv`` only, so another one is swapped in for the call. The app's own
    ``sys.exit`` status is returned (0 when it returns); a config that does not compose gives
    2 and one line on stderr, or Hydra's full report where ``HYDRA_FULL_ERROR=1`` is set. Its
    ``if __name__ == "__main__"`` block is ``sys.exit(run_app(main))``.
    """
    previous = os.environ.get(FULL_ERROR)
    asked_for_full_error = previous == "1"
    saved_argv = sys.argv
    if argv is not None:
        sys.argv = [saved_argv[0], *argv]
    os.environ[FULL_ERROR] = "1"
    try:
        app()
    except SystemExit as exit:
        return exit_status(exit)
    except (CompactHydraException, OmegaConfBaseException) as err:
        if asked_for_full_error:
            raise
        print(f"error: {one_line(err)}", file=sys.stderr)
        return BAD_INPUT
    finally:
        sys.argv = saved_argv
        if previous is None:
            os.environ.pop(FULL_ERROR, None)
        else:
            os.environ[FULL_ERROR] = previous
    return 0


def exit_status(exit: SystemExit) -> int:
    """The status a process exiting with ``exit`` has (None: 0; a message: 1, as Python does)."""
    if exit.code is None:
        return 0
    if isinstance(exit.code, int):
        return exit.code
    print(exit.code, file=sys.stderr)
    return 1


def one_line(err: BaseException) -> str:
    """The first line of a Hydra or OmegaConf error, and of the OmegaConf error behind it.

    ``Could not override 'statistc': Key 'statistc' not in 'KnownAnswerConfig'``, ``Error
    merging override resamples=abc: Value 'abc' of type 'str' could not be converted to
    Integer``, ``... Missing mandatory value: run_dir``.
    """
    text = _first_line(err).rstrip(".")
    if isinstance(err.__cause__, OmegaConfBaseException):
        text = f"{text}: {_first_line(err.__cause__)}"
    return text


def _first_line(err: BaseException) -> str:
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    return lines[0] if lines else type(err).__name__
