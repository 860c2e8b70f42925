"""Shared helpers: the real CLI entry point, and small simulated flights."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "fixtures"
CORPUS = ROOT.parent / "shared" / "corpus"


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run `inspectfly` through its installed console script (or the module)."""
    exe = shutil.which("inspectfly")
    cmd = [exe, *args] if exe else [sys.executable, "-m", "inspectfly_logs.cli", *args]
    return subprocess.run(cmd, capture_output=True, text=True, cwd=cwd, timeout=300)


@pytest.fixture
def cli():
    return run_cli
