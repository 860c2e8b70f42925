"""Shared helpers: the real CLI entry point, small simulated flights written to disk,
and a folder of mixed logs for batches."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from inspectfly_logs.sim import scenario_from_dict, simulate
from inspectfly_logs.sim.output import write_simulation

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "fixtures"
CORPUS = ROOT.parent / "shared" / "corpus"


def cli_command() -> list[str]:
    """`inspectfly`: its installed console script, or the module."""
    exe = shutil.which("inspectfly")
    return [exe] if exe else [sys.executable, "-m", "inspectfly_logs.cli"]


def run_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """Run `inspectfly` with `args`, capturing its output."""
    return subprocess.run([*cli_command(), *args], capture_output=True, text=True, cwd=cwd, timeout=300)


@pytest.fixture
def cli():
    return run_cli


def write_flight(out: Path, material: str, seed: int, draw: str = "nominal", **flight) -> Path:
    """A simulated flight with its truth and vehicle file beside it."""
    spec = {"surface": {"material": material, "draw": draw}, "flight": {"seed": seed, **flight}}
    write_simulation(simulate(scenario_from_dict(spec)), out)
    return out


@pytest.fixture(scope="session")
def mixed_dir(tmp_path_factory) -> Path:
    """Two good logs, a ROS 2 bag directory, a damaged MCAP and a text file."""
    root = tmp_path_factory.mktemp("mixed")
    shutil.copy(FIXTURES / "wood_bounce.mcap", root / "wood_bounce.mcap")
    shutil.copy(FIXTURES / "wood_bounce.vehicle.toml", root / "wood_bounce.vehicle.toml")
    (root / "site_b").mkdir()
    shutil.copy(FIXTURES / "cardboard_bounce.csv", root / "site_b" / "cardboard_bounce.csv")
    shutil.copy(FIXTURES / "cardboard_bounce.vehicle.toml", root / "site_b" / "cardboard_bounce.vehicle.toml")
    shutil.copytree(FIXTURES / "wood_bounce_ros2", root / "site_b" / "wood_bounce_ros2")
    shutil.copy(FIXTURES / "wood_bounce_ros2.vehicle.toml", root / "site_b" / "wood_bounce_ros2.vehicle.toml")
    data = (FIXTURES / "wood_bounce.mcap").read_bytes()
    (root / "damaged.mcap").write_bytes(data[:8] + bytes(64))  # the magic, then nothing readable
    (root / "notes.txt").write_text("flown on a windy day\n")
    return root
