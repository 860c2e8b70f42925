"""The report's figures: made headless, non-empty, one per impact, linked from
report.md only where the file exists."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from conftest import FIXTURES

pytest.importorskip("matplotlib")

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == PNG_MAGIC
    return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")


def _links(md: str) -> list[str]:
    return re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)


def test_figures_for_a_flight_with_several_impacts(cli, tmp_path):
    out = tmp_path / "report"
    result = cli("analyze", str(FIXTURES / "wood_multi.csv"), "--out", str(out), "--format", "json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    n = len(report["impacts"])
    assert n >= 2
    figures = sorted(p.name for p in (out / "figures").iterdir())
    assert figures == sorted(["flight.png", "bounces.png"] + [f"impact_{k:03d}.png" for k in range(1, n + 1)])
    for name in figures:
        w, h = _png_size(out / "figures" / name)
        assert w > 400 and h > 300
    md = (out / "report.md").read_text()
    links = _links(md)
    assert sorted(Path(link).name for link in links) == figures
    assert all((out / link).is_file() for link in links)


def test_figure_pixels_show_the_flight(cli, tmp_path):
    """Not a blank canvas: the three-stage plot has many distinct colours (traces,
    phase shading, dashed boundaries)."""
    from matplotlib.image import imread

    out = tmp_path / "r"
    assert cli("analyze", str(FIXTURES / "cardboard_contact.csv"), "--out", str(out)).returncode == 0
    img = imread(out / "figures" / "flight.png")
    colours = np.unique((img[..., :3] * 255).astype(np.uint8).reshape(-1, 3), axis=0)
    assert len(colours) > 50
    assert not (out / "figures" / "bounces.png").exists() or len(_links((out / "report.md").read_text())) == 4


def test_one_impact_no_bounces_figure_and_stale_figures_removed(cli, tmp_path):
    out = tmp_path / "r"
    (out / "figures").mkdir(parents=True)
    (out / "figures" / "impact_009.png").write_bytes(PNG_MAGIC)  # a previous run's
    assert cli("analyze", str(FIXTURES / "wood_bounce.csv"), "--out", str(out)).returncode == 0
    assert sorted(p.name for p in (out / "figures").iterdir()) == ["flight.png", "impact_001.png"]
    assert sorted(Path(link).name for link in _links((out / "report.md").read_text())) == \
        ["flight.png", "impact_001.png"]


def test_no_figures_links_nothing(cli, tmp_path):
    out = tmp_path / "r"
    assert cli("analyze", str(FIXTURES / "wood_bounce.csv"), "--out", str(out), "--no-figures").returncode == 0
    assert not (out / "figures").exists()
    assert _links((out / "report.md").read_text()) == []


def test_envelope_keeps_every_peak():
    from inspectfly_logs.viz.figures import envelope

    t = np.arange(1_000_000) * 1e-3
    v = np.zeros_like(t)
    spikes = np.array([1234, 500_000, 999_999])
    v[spikes] = [5.0, 7.0, 9.0]
    v[777_777] = -3.0
    te, ve = envelope(t, v)
    assert te.size <= 20_000
    assert np.all(np.diff(te) >= 0)
    for i in (*spikes, 777_777):
        assert v[i] in ve and t[i] in te
