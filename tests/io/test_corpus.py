"""Every third-party log of ../shared/corpus/thirdparty through `info` and `analyze`:
the exit codes expect.json gives, one stderr line on failure, no warning leaking, and
no input changed."""

from __future__ import annotations

import hashlib
import json
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from conftest import CORPUS, run_cli

THIRDPARTY = CORPUS / "thirdparty"
pytestmark = pytest.mark.slow  # 120 CLI runs


def _digest(path: Path) -> str:
    h = hashlib.sha256()
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    for f in files:
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def runs() -> dict[str, dict]:
    expect_path = THIRDPARTY / "expect.json"
    if not expect_path.is_file():
        pytest.fail(f"the shared corpus is missing ({expect_path}): these tests need ../shared beside the project")
    expect = json.loads(expect_path.read_text())["logs"]

    def run(name: str) -> tuple[str, dict]:
        path = THIRDPARTY / name
        before = _digest(path)
        info = run_cli("info", str(path))
        analyze = run_cli("analyze", str(path), "--mass", "2.5", "--format", "json")
        return name, {"expect": expect[name], "info": info, "analyze": analyze, "changed": _digest(path) != before}

    with ThreadPoolExecutor(2) as pool:
        return dict(pool.map(run, sorted(expect)))


def test_every_third_party_log(runs: dict[str, dict]) -> None:
    assert len(runs) >= 60
    problems = []
    for name, r in runs.items():
        info, analyze, expect = r["info"], r["analyze"], r["expect"]
        if info.returncode not in expect["info"]:
            problems.append(f"{name}: info exits {info.returncode}, expected {expect['info']}: {info.stderr.strip()}")
        if info.returncode == 0:
            missing = [t for t in expect["topics"] if t not in info.stdout]
            if missing:
                problems.append(f"{name}: info does not list {missing}")
        if analyze.returncode not in expect["analyze"] or analyze.returncode not in (0, 3, 4):
            problems.append(f"{name}: analyze exits {analyze.returncode}, expected {expect['analyze']}")
        if analyze.returncode == 0:
            report = json.loads(analyze.stdout)
            if analyze.stderr:
                problems.append(f"{name}: analyze succeeded but wrote to stderr: {analyze.stderr[:200]}")
            if report["schema_version"] != "1":
                problems.append(f"{name}: not a report")
        elif len(analyze.stderr.strip().splitlines()) != 1 or analyze.stdout:
            problems.append(f"{name}: analyze failed without exactly one stderr line: {analyze.stderr[:300]}")
        for what, result in (("info", info), ("analyze", analyze)):
            if "Warning" in result.stderr or "Traceback" in result.stderr:
                problems.append(f"{name}: {what} leaks a warning or traceback: {result.stderr[:300]}")
        if r["changed"]:
            problems.append(f"{name}: the input changed")
    assert not problems, "\n".join(problems)


def test_an_empty_mcap_is_listed_and_has_no_force(runs: dict[str, dict]) -> None:
    r = runs["foxglove-sdk/empty.mcap"]
    assert r["info"].returncode == 0 and "mcap" in r["info"].stdout
    assert r["analyze"].returncode == 4 and "no force signal" in r["analyze"].stderr


def test_a_csv_timed_in_nanoseconds_since_the_epoch(runs: dict[str, dict]) -> None:
    info = runs["plotjuggler/fake_joints.csv"]["info"]
    assert info.returncode == 0 and info.stderr == ""
    assert "duration  2.724 s" in info.stdout
    assert "read as ns since the epoch" in info.stdout
