"""The linters the Makefile names (`make lint`, `make typecheck`) pass on the tree, so CI keeps them passing."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def _run(tool: str, *args: str) -> subprocess.CompletedProcess[str]:
    exe = BIN / tool
    if not exe.exists():
        pytest.fail(f"{exe} is missing (fix: `make setup` installs the dev extras)")
    return subprocess.run([str(exe), *args], cwd=ROOT, capture_output=True, text=True, timeout=900, check=False)


def test_ruff_format_leaves_the_tree_as_it_is() -> None:
    out = _run("ruff", "format", "--check", "demolearn", "tests", "benchmarks", "diagnostics")
    assert out.returncode == 0, "run `make format`:\n" + out.stdout[-4000:] + out.stderr[-2000:]


def test_ruff_finds_nothing() -> None:
    out = _run("ruff", "check", "demolearn", "tests", "benchmarks", "diagnostics")
    assert out.returncode == 0, out.stdout + out.stderr


def test_mypy_finds_nothing_in_the_package() -> None:
    out = _run("mypy", "demolearn")
    assert out.returncode == 0, out.stdout[-4000:] + out.stderr[-2000:]
    assert "Success: no issues found" in out.stdout
