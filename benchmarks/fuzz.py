"""Damage the shipped fixtures at random and hold `inspectfly` to the contract on each.

    python benchmarks/fuzz.py [--runs 200] [--seed 0] [--jobs 2] [--keep DIR] [--corpus DIR]

Two kinds of damage: to the bytes (flipped bits, overwritten or zeroed runs, a cut,
a duplicated stretch) of every format in `fixtures/` (MCAP, ROS 1 bag, ROS 2 bag
directory, CSV), and to a CSV's meaning (NaN, ±inf and absurd cells, time going
backwards or far off, duplicated and shuffled rows, a dropped column, a constant
force, a handful of rows, text in a number column). Each damaged copy is run through
`analyze` or `replay` (JSON to stdout, or `--out`; now and then `--time header` or
`receive`) or `info`, and a run fails when:

- it exits with a code the contract does not give (0, 3 or 4 here) or prints a
  traceback or "internal error";
- `--format json` leaves anything but one JSON document on stdout;
- a CoR outside [0, 1.2] is reported as a number;
- the input was written to (its bytes' hash changed);
- `--out` left a folder on an exit other than 0, or one without its report.

`--corpus ../shared/corpus/thirdparty` damages the other tools' logs listed in its
`expect.json` too (those under 5 MB; analysed with a mass and a tool spring given).
Failing copies are kept (under `--keep`, default a temporary folder) with the command
that failed, to reproduce. Takes about 1 s a run on 2 cores. Found so far: a ROS 2
bag whose SQLite3 storage rosbags met damaged part-way (apsw's error), a metadata.yaml
topic without a type, a CSV time of 1e300, a `.db3`'s stamps ~1e18 ns apart, velocity
cells of 1e300, a ROS 1 state String cut short before its length.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import random
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "fixtures"
LOGS = ["wood_bounce.mcap", "wood_bounce.bag", "wood_bounce_ros2", "wood_bounce.csv", "cardboard_contact.csv",
        "wood_multi.csv", "cardboard_bounce.csv"]
BYTE_DAMAGE = ("flip", "overwrite", "zero", "cut", "duplicate")
CSV_DAMAGE = ("nan", "inf", "absurd", "backwards", "far", "duplicate_rows", "shuffle", "drop_column", "constant",
              "few_rows", "text")


def _vehicle_args(source: Path) -> list[str]:
    vehicle = FIXTURES / f"{source.name.split('.')[0]}.vehicle.toml"
    if source.parent == FIXTURES and vehicle.is_file():
        return ["--vehicle", str(vehicle)]
    return ["--mass", "2.0", "--tool-stiffness", "5e4"]


def corpus_logs(corpus: Path) -> list[Path]:
    """The logs `expect.json` lists under `corpus`, under 5 MB each."""
    listed = json.loads((corpus / "expect.json").read_text())["logs"]

    def size(p: Path) -> int:
        return sum(f.stat().st_size for f in p.rglob("*") if f.is_file()) if p.is_dir() else p.stat().st_size

    return [corpus / name for name in sorted(listed) if (corpus / name).exists() and size(corpus / name) < 5e6]


def _damage_bytes(rng: random.Random, data: bytearray, how: str) -> bytearray:
    if not data:  # an empty file stays one
        return data
    i = rng.randrange(len(data))
    if how == "flip":
        for _ in range(rng.randint(1, 5)):
            j = rng.randrange(len(data))
            data[j] ^= 1 << rng.randrange(8)
    elif how == "overwrite":
        for _ in range(rng.randint(20, 200)):
            data[rng.randrange(len(data))] = rng.randrange(256)
    elif how == "zero":
        n = rng.randint(1, 4096)
        data[i : i + n] = bytes(len(data[i : i + n]))
    elif how == "cut":
        data = data[:i]
    else:
        n = rng.randint(1, 4096)
        data[i:i] = data[i : i + n]
    return data


def _damage_csv(rng: random.Random, path: Path, how: str) -> None:
    import numpy as np
    import pandas as pd

    df = pd.read_csv(path)
    numbers = [c for c in df.columns if c != "state"]
    rows = rng.sample(range(len(df)), rng.randint(1, max(1, len(df) // 3)))
    if how in ("nan", "inf", "absurd"):
        value = {"nan": np.nan, "inf": rng.choice([np.inf, -np.inf]), "absurd": rng.choice([1e300, -1e300, 1e18])}[how]
        df.loc[rows, rng.choice(numbers)] = value
    elif how == "backwards":
        df.loc[rng.randrange(1, len(df)) :, "t"] -= rng.uniform(0.001, 5.0)
    elif how == "far":
        df.loc[rows[:3], "t"] = rng.choice([1e300, -1e300, 1.7e9, 1e12])
    elif how == "duplicate_rows":
        i = rng.randrange(len(df))
        df = pd.concat([df.iloc[:i], df.iloc[i : i + rng.randint(1, 500)], df.iloc[i:]])
    elif how == "shuffle":
        i, n = rng.randrange(len(df)), rng.randint(2, 200)
        df = pd.concat([df.iloc[:i], df.iloc[i : i + n].sample(frac=1, random_state=i), df.iloc[i + n :]])
    elif how == "drop_column":
        df = df.drop(columns=[rng.choice([c for c in df.columns if c not in ("t", "force_n")])])
    elif how == "constant":
        df["force_n"] = rng.choice([0.0, 5.0])
    elif how == "few_rows":
        df = df.iloc[: rng.randint(0, 12)]
    else:
        column = rng.choice(numbers)
        df[column] = df[column].astype(object)
        df.loc[rows[:5], column] = "x"
    df.to_csv(path, index=False)


def _digest(path: Path) -> str:
    files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
    h = hashlib.sha256()
    for f in files:
        h.update(f.read_bytes())
    return h.hexdigest()


def _one(args: tuple[int, int, Path, list[Path]]) -> dict:
    run, seed, keep, sources = args
    rng = random.Random(seed * 1_000_003 + run)
    source = rng.choice(sources)
    name = source.name
    work = Path(tempfile.mkdtemp(prefix=f"fuzz{run:04d}_"))
    log = work / name
    if source.is_dir():
        shutil.copytree(source, log)
        target = rng.choice(sorted(f for f in log.rglob("*") if f.is_file()))
    else:
        shutil.copy(source, log)
        target = log
    if name.endswith(".csv") and source.parent == FIXTURES and rng.random() < 0.5:
        how = rng.choice(CSV_DAMAGE)
        _damage_csv(rng, target, how)
    else:
        how = rng.choice(BYTE_DAMAGE)
        target.write_bytes(bytes(_damage_bytes(rng, bytearray(target.read_bytes()), how)))
    command = rng.choice(["analyze", "analyze", "analyze", "info", "replay"])
    out = work / "out"
    argv = [sys.executable, "-m", "inspectfly_logs", command, str(log)]
    argv += _vehicle_args(source) if command in ("analyze", "replay") else []
    if rng.random() < 0.2:
        argv += ["--time", rng.choice(["header", "receive"])]
    as_json = rng.random() < 0.6
    if command != "info" and not as_json and rng.random() < 0.5:
        argv += ["--out", str(out)] + (["--no-figures"] if command == "analyze" else [])
    elif as_json:
        argv += ["--format", "json"]
    before = _digest(log)
    p = subprocess.run(argv, capture_output=True, text=True, timeout=600, cwd=work)
    problems = []
    if p.returncode not in (0, 3, 4):
        problems.append(f"exit {p.returncode}")
    if "Traceback" in p.stderr or "internal error" in p.stderr:
        problems.append("traceback / internal error")
    if as_json and p.returncode == 0:
        try:
            report = json.loads(p.stdout)
        except ValueError as exc:
            problems.append(f"stdout is not one JSON document ({exc})")
            report = {}
        for imp in report.get("impacts", []) if isinstance(report, dict) else []:
            cor = imp.get("cor")
            if cor is not None and not 0.0 <= cor <= 1.2:
                problems.append(f"CoR {cor} reported as a number")
    if _digest(log) != before:
        problems.append("the input was written to")
    if "--out" in argv:
        if p.returncode != 0 and out.exists():
            problems.append(f"--out left a folder on exit {p.returncode}")
        report_file = out / ("replay.json" if command == "replay" else "report.json")
        if p.returncode == 0 and not report_file.is_file():
            problems.append(f"--out without its {report_file.name}")
    result = {"run": run, "log": name, "damage": how, "command": " ".join(argv[3:]), "exit": p.returncode,
              "problems": problems, "said": (p.stderr.strip().splitlines() or [""])[-1][:160]}
    if problems:
        shutil.move(str(work), str(keep / work.name))
        (keep / work.name / "FAILED.txt").write_text(json.dumps(result, indent=1) + "\n" + p.stderr[-4000:])
    else:
        shutil.rmtree(work)
    return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--keep", type=Path, default=None, help="where failing copies are kept")
    ap.add_argument("--corpus", type=Path, default=None, help="also the logs a corpus' expect.json lists")
    a = ap.parse_args()
    sources = [FIXTURES / name for name in LOGS] + (corpus_logs(a.corpus) if a.corpus else [])
    keep = a.keep or Path(tempfile.mkdtemp(prefix="inspectfly_fuzz_"))
    keep.mkdir(parents=True, exist_ok=True)
    failed = 0
    exits: dict[int, int] = {}
    with ThreadPoolExecutor(a.jobs) as pool:
        for r in pool.map(_one, [(i, a.seed, keep, sources) for i in range(a.runs)]):
            exits[r["exit"]] = exits.get(r["exit"], 0) + 1
            if r["problems"]:
                failed += 1
                print(f"FAIL run {r['run']}: {r['log']} ({r['damage']}), {r['command']}: {'; '.join(r['problems'])}"
                      f" — {r['said']}", flush=True)
    print(f"{a.runs} runs, {failed} failed; exit codes {dict(sorted(exits.items()))}"
          + (f"; failing copies in {keep}" if failed else ""))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
