"""Damage the shipped fixtures at random and hold `inspectfly` to the contract on each.

    python benchmarks/fuzz.py [--runs 200] [--seed 0] [--jobs 2] [--keep DIR] [--corpus DIR]

Three kinds of damage: to the bytes (flipped bits, overwritten or zeroed runs, a cut,
a duplicated stretch) of every format in `fixtures/` (MCAP, ROS 1 bag, ROS 2 bag
directory, CSV); to a CSV's meaning (NaN, ±inf and absurd cells, time going
backwards or far off, duplicated and shuffled rows, a dropped column, a constant
force, a handful of rows, text in a number column); and to a bag's or an MCAP's
messages in a container written whole again (payloads cut, overlong, zeroed or
garbage, header stamps damaged, log times backwards or far off, messages duplicated
or reordered, a topic gone, empty, or declared as another type; MCAP chunked or not,
compressed or not, with or without summary offsets). Each damaged copy is run through
`analyze` or `replay` (JSON to stdout, or `--out`; now and then `--time header` or
`receive`), `info`, or `batch` on its folder, and a run fails when:

- it exits with a code the contract does not give (0, 3 or 4 here; 2 for a replay
  whose velocity the damage took) or prints a traceback or "internal error";
- `--format json` leaves anything but one JSON document on stdout;
- a CoR outside [0, 1.2] is reported as a number;
- the input was written to (its bytes' hash changed);
- `--out` left a folder on an exit other than 0, or one without its report;
- `batch` exits other than 0 or 5 (2 where its folder holds no log it reads), or
  leaves no `summary.json`.

`--corpus ../shared/corpus/thirdparty` damages the other tools' logs listed in its
`expect.json` too (those under 5 MB; analysed with a mass and a tool spring given).
Failing copies are kept (under `--keep`, default a temporary folder) with the command
that failed, to reproduce. Takes about 1 s a run on 2 cores. Found so far: a ROS 2
bag whose SQLite3 storage rosbags met damaged part-way (apsw's error), a metadata.yaml
topic without a type, a CSV time of 1e300, a `.db3`'s stamps ~1e18 ns apart, velocity
cells of 1e300, a ROS 1 state String cut short before its length, an MCAP schema
whose text its ROS decoder could not parse (and genpy's DeserializationError), a
velocity stamped days from the force (the replay's controller ticked through them).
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
RUN_TIMEOUT_S = 180  # one command on one damaged log; killed past it, and counted as failed
BYTE_DAMAGE = ("flip", "overwrite", "zero", "cut", "duplicate")
CSV_DAMAGE = ("nan", "inf", "absurd", "backwards", "far", "duplicate_rows", "shuffle", "drop_column", "constant",
              "few_rows", "text")
MESSAGE_DAMAGE = ("payload_cut", "payload_garbage", "payload_zero", "payload_long", "stamp", "times_backwards",
                  "times_far", "duplicate", "drop_topic", "empty_topic", "retype", "reorder")
OTHER_TYPES = ("std_msgs/msg/Float64", "std_msgs/msg/String", "geometry_msgs/msg/Vector3Stamped",
               "geometry_msgs/msg/WrenchStamped", "geometry_msgs/msg/TwistStamped", "nav_msgs/msg/Odometry")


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


Message = tuple[str, str, int, bytes | None]  # topic, type, log time (ns), serialized payload (None: none)


def _read_messages(log: Path) -> list[Message]:
    if log.suffix == ".mcap":
        from mcap.reader import make_reader

        with log.open("rb") as f:
            return [(ch.topic, sc.name, m.log_time, bytes(m.data)) for sc, ch, m in make_reader(f).iter_messages()]
    from rosbags.highlevel import AnyReader

    with AnyReader([log]) as reader:
        return [(c.topic, c.msgtype, t, bytes(d)) for c, t, d in reader.messages()]


def _mcap_schemas(log: Path) -> dict[str, bytes]:
    """An MCAP's schema texts by type name (written back with the messages)."""
    from mcap.reader import make_reader

    with log.open("rb") as f:
        summary = make_reader(f).get_summary()
    return {sc.name: sc.data for sc in summary.schemas.values()} if summary else {}


def _write_messages(log: Path, messages: list[Message], rng: random.Random,
                    schemas: dict[str, bytes] | None = None) -> None:
    """The messages as a log of the same format, written again (MCAP: chunked or not,
    each type with its `schemas` text where it has one)."""
    if log.suffix == ".mcap":
        from mcap.writer import CompressionType, Writer

        compression = rng.choice([CompressionType.NONE, CompressionType.ZSTD, CompressionType.LZ4])
        with log.open("wb") as f:
            w = Writer(f, compression=compression, use_chunking=rng.random() < 0.8,
                       use_summary_offsets=rng.random() < 0.8)
            w.start("ros2", "fuzz")
            channels: dict[tuple[str, str], int] = {}
            for topic, msgtype, t, data in messages:
                if (topic, msgtype) not in channels:
                    schema = w.register_schema(msgtype, "ros2msg", (schemas or {}).get(msgtype, b""))
                    channels[topic, msgtype] = w.register_channel(topic, "cdr", schema)
                if data is not None:
                    w.add_message(channels[topic, msgtype], t, data, t)
            w.finish()
        return
    from rosbags.typesys import Stores, get_typestore

    if log.is_dir():
        from rosbags.rosbag2 import Writer as Writer2

        shutil.rmtree(log)
        store, writer = get_typestore(Stores.ROS2_HUMBLE), Writer2(log, version=9)
    else:
        from rosbags.rosbag1 import Writer as Writer1

        log.unlink()
        store, writer = get_typestore(Stores.ROS1_NOETIC), Writer1(log)
    with writer:
        conns = {}
        for topic, msgtype, t, data in messages:
            if (topic, msgtype) not in conns:
                conns[topic, msgtype] = writer.add_connection(topic, msgtype, typestore=store)
            if data is not None:
                writer.write(conns[topic, msgtype], t, data)


def _damage_messages(rng: random.Random, log: Path, how: str) -> None:
    """A log whose container is whole but whose messages are not: cut, garbage or
    overlong payloads, damaged header stamps, log times backwards or far off,
    duplicated or reordered messages, a topic gone or empty, a topic of another type."""
    messages = _read_messages(log)
    schemas = _mcap_schemas(log) if log.suffix == ".mcap" else None
    topics = sorted({m[0] for m in messages})
    topic = rng.choice(topics)
    mine = [i for i, m in enumerate(messages) if m[0] == topic]
    some = rng.sample(mine, rng.randint(1, max(1, len(mine) // rng.choice([1, 3, 20]))))
    for i in some if how.startswith("payload") or how in ("stamp", "times_far") else []:
        name, msgtype, t, data = messages[i]
        if how == "payload_cut":
            data = data[: rng.randrange(len(data) + 1)]
        elif how == "payload_garbage":
            data = rng.randbytes(len(data))
        elif how == "payload_zero":
            data = bytes(len(data))
        elif how == "payload_long":
            data = data + rng.randbytes(rng.randint(1, 64))
        elif how == "stamp" and len(data) >= 12:  # the header's stamp: after CDR's 4-byte head, or ROS 1's seq
            at = 4
            stamp = rng.choice([b"\xff" * 8, bytes(8), rng.randbytes(8)])
            data = data[:at] + stamp + data[at + 8 :]
        elif how == "times_far":
            t = rng.choice([0, 1, 4 * 10**18, t + 10**15])  # (ROS 1 stamps: u32 seconds)
        messages[i] = (name, msgtype, t, data)
    if how == "times_backwards":
        cut = rng.randrange(len(messages))
        shift = rng.randint(1, 5 * 10**9)
        messages = messages[:cut] + [(a, b, max(t - shift, 0), d) for a, b, t, d in messages[cut:]]
    elif how == "duplicate":
        messages = messages + [messages[i] for i in some]
        messages.sort(key=lambda m: m[2])
    elif how == "reorder":
        i, n = rng.randrange(len(messages)), rng.randint(2, 200)
        block = messages[i : i + n]
        rng.shuffle(block)
        messages[i : i + n] = [(a, b, t, d) for (a, b, _, d), (_, _, t, _) in zip(block, messages[i : i + n])]
    elif how == "drop_topic":
        messages = [m for m in messages if m[0] != topic]
    elif how == "empty_topic":
        messages = [m for m in messages if m[0] != topic] + [(topic, messages[mine[0]][1], 0, None)]
    elif how == "retype":
        other = rng.choice([x for x in OTHER_TYPES if x != messages[mine[0]][1]])
        messages = [(a, other if a == topic else b, t, d) for a, b, t, d in messages]
    _write_messages(log, messages, rng, schemas)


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
    (work / "logs").mkdir()
    log = work / "logs" / name  # a folder of its own: `batch` is given the folder
    if source.is_dir():
        shutil.copytree(source, log)
        target = rng.choice(sorted(f for f in log.rglob("*") if f.is_file()))
    else:
        shutil.copy(source, log)
        target = log
    if name.endswith(".csv") and source.parent == FIXTURES and rng.random() < 0.5:
        how = rng.choice(CSV_DAMAGE)
        _damage_csv(rng, target, how)
    elif not name.endswith(".csv") and source.parent == FIXTURES and rng.random() < 0.5:
        how = rng.choice(MESSAGE_DAMAGE)
        _damage_messages(rng, log, how)
    else:
        how = rng.choice(BYTE_DAMAGE)
        target.write_bytes(bytes(_damage_bytes(rng, bytearray(target.read_bytes()), how)))
    command = rng.choice(["analyze", "analyze", "analyze", "info", "replay", "batch"])
    out = work / "out"
    if command == "batch":  # the folder, as a season's logs are run: a summary whatever each log does
        argv = [sys.executable, "-m", "inspectfly_logs", "batch", str(log.parent), "--out", str(out),
                "--no-figures", "--jobs", "1", "--format", "json", *_vehicle_args(source)]
        as_json = True
    else:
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
    try:
        p = subprocess.run(argv, capture_output=True, text=True, timeout=RUN_TIMEOUT_S, cwd=work)
    except subprocess.TimeoutExpired:  # a hang is a finding too (a fixture's run takes seconds)
        p = subprocess.CompletedProcess(argv, -9, "", f"no answer in {RUN_TIMEOUT_S} s")
    problems = []
    # replay on a log whose velocity is gone: exit 2, the user must name one (README: exit codes);
    # a batch finishes (0), or finishes with a log failed (5), its summary written either way
    allowed = (0, 3, 4) + ((2,) if command == "replay" and "replay needs a velocity signal" in p.stderr else ())
    if command == "batch":  # (a folder of a format we do not read, such as PX4's .ulg, holds no log: exit 2)
        allowed = (0, 5, 2) if "no log found" in p.stderr else (0, 5)
        if p.returncode in (0, 5) and not (out / "summary.json").is_file():
            problems.append("batch without its summary.json")
    if p.returncode not in allowed:
        problems.append(f"exit {p.returncode}")
    if "Traceback" in p.stderr or "internal error" in p.stderr:
        problems.append("traceback / internal error")
    if as_json and p.returncode in (0, 5):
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
    if "--out" in argv and command != "batch":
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
