"""The README's quick commands run as written: every block after a ``<!-- readme-test -->``.

Bash blocks run line by line, in order, in a fresh folder holding links to the repository's
commands (so ``outputs/`` and ``data/`` land there); Python blocks run in the same folder after
them. A README command that needs longer than about a minute is not marked, and is measured by
its own benchmark or experiment instead.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
MARKER = "<!-- readme-test -->"
BLOCK = re.compile(r"```(\w+)\n(.*?)```", re.S)
COMMANDS = ("train.py", "evaluate.py", "prepare.py")


def marked_blocks(text: str) -> list[tuple[str, str]]:
    """(language, body) of each fenced block that directly follows the marker."""
    blocks = []
    for part in text.split(MARKER)[1:]:
        match = BLOCK.match(part.lstrip("\n"))
        assert match, f"{MARKER} must be followed by a fenced block: {part[:80]!r}"
        blocks.append((match.group(1), match.group(2)))
    return blocks


def shell_lines(body: str) -> list[str]:
    """The commands of a bash block, comments dropped and ``python`` made this interpreter."""
    lines = []
    for line in body.splitlines():
        command = line.split("#", 1)[0].strip()
        if command:
            lines.append(re.sub(r"^python\b", sys.executable, command))
    return lines


def run(command: list[str] | str, cwd: Path, shell: bool = False) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    return subprocess.run(
        command, cwd=cwd, shell=shell, capture_output=True, text=True, timeout=900, env=env
    )


def test_marked_blocks_are_found():
    blocks = marked_blocks((REPO / "README.md").read_text())
    assert {language for language, _ in blocks} == {"bash", "python"}
    assert marked_blocks("x\n<!-- readme-test -->\n```bash\necho hi\n```\n") == [
        ("bash", "echo hi\n")
    ]


@pytest.mark.slow
def test_the_readmes_quick_commands_run_as_written(tmp_path):
    for name in COMMANDS:
        (tmp_path / name).symlink_to(REPO / name)
    blocks = marked_blocks((REPO / "README.md").read_text())
    for language, body in sorted(blocks, key=lambda block: block[0] != "bash"):
        if language == "bash":
            for command in shell_lines(body):
                result = run(command, tmp_path, shell=True)
                assert result.returncode == 0, (command, result.stderr[-3000:])
        else:
            result = run([sys.executable, "-c", body], tmp_path)
            assert result.returncode == 0, result.stderr[-3000:]
            assert "MEE of the planned lane change" in result.stdout, result.stdout
