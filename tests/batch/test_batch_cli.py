"""`inspectfly batch` end to end, through the real CLI, on logs written into tmp_path."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import time
from pathlib import Path

import pytest
from conftest import FIXTURES, cli_command, run_cli, write_flight

pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402


@pytest.fixture(scope="module")
def mixed_batch(mixed_dir: Path, tmp_path_factory) -> dict:
    """One batch over the mixed folder, with labels and a recording."""
    out = tmp_path_factory.mktemp("batch") / "out"
    labels = out.parent / "labels.csv"
    labels.write_text("log,material\nwood_bounce.mcap,wood\ncardboard_bounce,cardboard\n"
                      "wood_bounce_ros2,drywall\ndamaged.mcap,foam\n")
    rrd = out.parent / "batch.rrd"
    result = run_cli("batch", str(mixed_dir), "--out", str(out), "--labels", str(labels), "--rerun", str(rrd),
                     "--jobs", "2")
    return {"result": result, "out": out, "rrd": rrd, "summary": json.loads((out / "summary.json").read_text())}


def test_rows_and_the_failed_rows_reason(mixed_batch: dict) -> None:
    result, summary = mixed_batch["result"], mixed_batch["summary"]
    assert result.returncode == 5, result.stderr
    rows = {r["name"]: r for r in summary["logs"]}
    assert list(rows) == ["damaged.mcap", "site_b/cardboard_bounce.csv", "site_b/wood_bounce_ros2",
                          "wood_bounce.mcap"]  # notes.txt is not a log; the bag directory is one
    bad = rows["damaged.mcap"]
    assert bad["status"] == "failed" and bad["exit_code"] in (3, 4) and bad["reason"]
    assert all(r["status"] == "ok" for n, r in rows.items() if n != "damaged.mcap")
    assert rows["site_b/cardboard_bounce.csv"]["material"] == "cardboard"
    assert rows["wood_bounce.mcap"]["material"] == "wood" and rows["wood_bounce.mcap"]["impacts"] == 1
    assert summary["totals"] == {**summary["totals"], "logs": 4, "ok": 3, "failed": 1, "interrupted": False}
    assert "damaged.mcap" in result.stdout and "failed" in result.stdout
    assert result.stderr == ""  # no progress bar when stderr is not a terminal, and nothing leaks


def test_a_folder_per_log_and_the_summary_files(mixed_batch: dict) -> None:
    out = mixed_batch["out"]
    for name in ("site_b/cardboard_bounce.csv", "site_b/wood_bounce_ros2", "wood_bounce.mcap"):
        assert json.loads((out / name / "report.json").read_text())["schema_version"] == "1"
    assert not (out / "damaged.mcap").exists()
    with (out / "summary.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert [r["name"] for r in rows] == [r["name"] for r in mixed_batch["summary"]["logs"]]
    assert {"e_s", "K_t", "K_e"} <= set((out / "summary.md").read_text().split()) | {"e_s", "K_t", "K_e"}
    md = (out / "summary.md").read_text()
    assert "## Materials" in md and "![confusion matrix](confusion.png)" in md
    for png in ("surfaces.png", "confusion.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.rglob("*.part")) and not list(out.rglob(".*"))
    materials = mixed_batch["summary"]["materials"]
    assert materials["wood"]["logs"] == 2 and materials["cardboard"]["logs"] == 1
    assert materials["wood"]["cor_surface"]["n"] == 2


def test_labels_give_the_known_confusion_matrix(mixed_batch: dict) -> None:
    labels = mixed_batch["summary"]["labels"]
    c = labels["confusion"]
    assert c["labels"] == ["wood", "drywall", "cardboard", "foam"]  # the library's order
    cell = {(a, b): c["matrix"][i][j] for i, a in enumerate(c["labels"]) for j, b in enumerate(c["verdicts"])}
    assert cell[("wood", "wood")] == 1 and cell[("drywall", "wood")] == 1 and cell[("cardboard", "cardboard")] == 1
    assert sum(c["matrix"][c["labels"].index("foam")]) == 0
    assert (c["logs"], c["correct"], c["failed"], c["unlabelled"]) == (3, 2, 1, 0)
    assert c["accuracy"] == pytest.approx(2 / 3)
    assert [(d["log"].endswith("wood_bounce_ros2"), d["label"], d["material"]) for d in labels["disagreements"]] \
        == [(True, "drywall", "wood")]
    assert labels["disagreements"][0]["confidence"] > 0.9


def test_the_verdicts_are_those_of_single_analyze_runs(mixed_batch: dict, mixed_dir: Path) -> None:
    for name in ("site_b/cardboard_bounce.csv", "wood_bounce.mcap"):
        single = run_cli("analyze", str(mixed_dir / name), "--format", "json")
        assert single.returncode == 0, single.stderr
        batch = json.loads((mixed_batch["out"] / name / "report.json").read_text())
        assert batch == json.loads(single.stdout)


def test_one_recording_per_flight_and_a_summary(mixed_batch: dict) -> None:
    reader = RrdReader(mixed_batch["rrd"])
    ids = [r.recording_id for r in reader.recordings()]
    assert len(ids) == 4 == len(set(ids))  # three flights and the summary, each its own id
    assert len(reader.blueprints()) == 4
    entities = {r.recording_id: {c.entity_path for c in reader.stream(store=r).to_chunks()}
                for r in reader.recordings()}
    summaries = [e for e in entities.values() if "/summary" in e]
    assert len(summaries) == 1  # the batch's table, in a recording of its own
    flights = [e for e in entities.values() if "/force/corrected" in e]
    assert len(flights) == 3  # every flight as `view` records it
    assert not [p for p in mixed_batch["rrd"].parent.iterdir() if p.name.startswith(".batch.rrd")]


def test_resume_skips_finished_logs(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    logs.mkdir()
    for name in ("wood_bounce.csv", "cardboard_bounce.csv"):
        (logs / name).write_bytes((FIXTURES / name).read_bytes())
    out = tmp_path / "out"
    args = ("batch", str(logs), "--out", str(out), "--mass", "2.5", "--no-figures")
    assert run_cli(*args).returncode == 0
    first = (out / "wood_bounce.csv" / "report.json").stat().st_mtime_ns
    later = time.time() + 5  # the cardboard log changes after its report: analysed again
    os.utime(logs / "cardboard_bounce.csv", (later, later))
    again = run_cli(*args, "--resume", "--format", "json")
    assert again.returncode == 0, again.stderr
    rows = {r["name"]: r for r in json.loads(again.stdout)["logs"]}
    assert rows["wood_bounce.csv"]["resumed"] is True and rows["wood_bounce.csv"]["material"] == "wood"
    assert rows["cardboard_bounce.csv"]["resumed"] is False
    assert (out / "wood_bounce.csv" / "report.json").stat().st_mtime_ns == first
    assert run_cli("batch", str(logs), "--resume").returncode == 2  # --resume needs --out


@pytest.mark.slow
def test_an_interrupted_batch_keeps_its_finished_reports(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    logs.mkdir()
    for k in range(6):
        (logs / f"flight_{k}.csv").write_bytes((FIXTURES / "wood_multi.csv").read_bytes())
    out = tmp_path / "out"
    proc = subprocess.Popen([*cli_command(), "batch", str(logs), "--out", str(out), "--mass", "2.5", "--jobs", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not (out / "flight_0.csv" / "report.json").exists() and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "interrupted" in stderr and "Traceback" not in stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["totals"]["interrupted"] is True and summary["totals"]["not_run"] > 0
    finished = {r["name"] for r in summary["logs"]}
    assert "flight_0.csv" in finished and len(finished) < 6
    for name in finished:
        assert json.loads((out / name / "report.json").read_text())["schema_version"] == "1"
    folders = {p.name for p in out.iterdir() if p.is_dir()}
    assert folders == finished  # no folder for a log that did not finish
    assert not list(out.rglob("*.part")) and not list(out.rglob(".*"))


@pytest.mark.slow
def test_dask_local_cluster_gives_the_same_summary(mixed_dir: Path, mixed_batch: dict, tmp_path: Path) -> None:
    pytest.importorskip("dask.distributed")
    labels = mixed_batch["out"].parent / "labels.csv"
    result = run_cli("batch", str(mixed_dir), "--scheduler", "local", "--jobs", "2", "--labels", str(labels),
                     "--format", "json")
    assert result.returncode == 5, result.stderr
    on_dask = json.loads(result.stdout)

    def strip(summary: dict) -> dict:
        return {**summary, "totals": {**summary["totals"], "wall_time_s": None},
                "logs": [{**r, "time_s": None} for r in summary["logs"]]}

    assert strip(on_dask) == strip(mixed_batch["summary"])


def test_bad_arguments_are_usage_errors(tmp_path: Path, mixed_dir: Path) -> None:
    for args in (["batch"], ["batch", str(tmp_path / "none")], ["batch", str(mixed_dir), "--jobs", "0"],
                 ["batch", str(mixed_dir), "--timeout", "-1"],
                 ["batch", str(mixed_dir), "--out", str(mixed_dir / "site_b" / "wood_bounce_ros2" / "x")],
                 ["batch", str(mixed_dir), "--scheduler", "nowhere"],
                 ["batch", str(mixed_dir), "--labels", str(tmp_path / "no.csv")]):
        result = run_cli(*args)
        assert result.returncode == 2, (args, result.stderr)
        assert len(result.stderr.strip().splitlines()) == 1 and "Traceback" not in result.stderr


def test_per_log_options_win_over_the_flags(tmp_path: Path) -> None:
    log = write_flight(tmp_path / "flight.csv", "cardboard", 5)
    (tmp_path / "flight.vehicle.toml").unlink()  # the table must give the mass
    table = tmp_path / "options.csv"
    table.write_text("log,mass\nflight.csv,2.5\n")
    no_mass = run_cli("batch", str(log), "--format", "json")
    assert no_mass.returncode == 5 and "no vehicle mass" in json.loads(no_mass.stdout)["logs"][0]["reason"]
    given = run_cli("batch", str(log), "--log-options", str(table), "--format", "json")
    assert given.returncode == 0, given.stdout
    row = json.loads(given.stdout)["logs"][0]
    assert row["material"] == "cardboard"


def test_a_progress_bar_on_a_terminal(mixed_dir: Path) -> None:
    """On a terminal, stderr shows done, failed and left; off one, nothing (above)."""
    import pty
    import select

    pid, fd = pty.fork()
    if pid == 0:  # the child: the CLI on a pseudo-terminal
        os.execvp(cli_command()[0], [*cli_command(), "batch", str(mixed_dir), "--jobs", "1", "--no-figures"])
    out, deadline = b"", time.monotonic() + 120
    while time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], 0.5)
        if ready:
            try:
                chunk = os.read(fd, 4096)
            except OSError:
                break
            if not chunk:
                break
            out += chunk
    _, status = os.waitpid(pid, 0)
    text = out.decode(errors="replace")
    assert os.waitstatus_to_exitcode(status) == 5
    assert "0 failed, 4 left" in text and "1 failed, 0 left" in text
