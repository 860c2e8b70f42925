"""Which logs a batch's paths name, and the per-log tables (labels, options).

A directory is searched recursively for `.mcap`, `.bag`, `.db3` and `.csv` files and
for ROS 2 bag directories (a folder with a `metadata.yaml`), which are one log each:
their storage files are not logs of their own. A path that does not exist is taken as
a glob. A file named explicitly is a log whatever its name (if it is not, its row says
so); inside a directory, other files (truth, vehicle files, notes) are not logs.
"""

from __future__ import annotations

import csv
import glob
import os
from pathlib import Path

from ..errors import UsageError

LOG_SUFFIXES = (".mcap", ".bag", ".db3", ".csv")
GLOB_CHARS = set("*?[")


def is_bag_dir(path: Path) -> bool:
    return path.is_dir() and (path / "metadata.yaml").is_file()


def _search(folder: Path, skip: set[Path]) -> list[Path]:
    found: list[Path] = []
    for root, dirs, files in os.walk(folder, followlinks=False):
        here = Path(root)
        keep = []
        for d in sorted(dirs):
            sub = here / d
            if d.startswith(".") or sub.resolve() in skip:
                continue
            if is_bag_dir(sub):
                found.append(sub)
            else:
                keep.append(d)
        dirs[:] = keep
        found += [here / f for f in sorted(files)
                  if f.lower().endswith(LOG_SUFFIXES) and not f.startswith(".") and (here / f).resolve() not in skip]
    return sorted(found)


def find_logs(paths: list[str], skip: list[Path] | None = None) -> list[Path]:
    """The logs the paths name, each once, in a stable order. `skip`: paths that are
    never logs here (the batch's own outputs and tables)."""
    if not paths:
        raise UsageError("batch needs at least one PATH (a log, a directory or a glob)")
    skip_set = {Path(p).resolve() for p in skip or []}
    logs: list[Path] = []
    for given in paths:
        path = Path(given)
        if path.exists():
            matches = [path]
        elif GLOB_CHARS & set(given):
            matches = [Path(m) for m in sorted(glob.glob(given, recursive=True))]
            if not matches:
                raise UsageError(f"no file matches {given!r}")
        else:
            raise UsageError(f"no such file or directory: {given}")
        for m in matches:
            if m.resolve() in skip_set:
                continue
            if m.is_dir() and not is_bag_dir(m):
                logs += _search(m, skip_set)
            else:
                logs.append(m)
    seen: set[Path] = set()
    unique = []
    for log in logs:
        key = log.resolve()
        if key not in seen:
            seen.add(key)
            unique.append(log)
    return unique


def log_names(logs: list[Path]) -> dict[Path, str]:
    """A folder name per log, unique in the batch: its path from the logs' common folder."""
    if not logs:
        return {}
    resolved = [log.resolve() for log in logs]
    root = Path(os.path.commonpath([r.parent for r in resolved]))
    return {log: r.relative_to(root).as_posix() for log, r in zip(logs, resolved)}


class LogTable:
    """A CSV with a `log` column: a log's row is found by its path (absolute, or relative
    to the table's folder or to the working directory) or by its name (with or without
    its suffix). Indexed once, so a season's table against a season's logs is a lookup
    per log, not a scan."""

    def __init__(self, path: Path, rows: list[dict[str, str]]) -> None:
        self.path = path
        self.rows = rows
        self._by_path: dict[Path, int] = {}
        self._by_name: dict[str, int] = {}
        for k, row in enumerate(rows):  # a later row corrects an earlier one
            key = Path(row["log"])
            bases = [Path.cwd()] if key.is_absolute() else [path.parent, Path.cwd()]
            for base in bases:
                self._by_path[(base / key).resolve()] = k
            if len(key.parts) == 1:
                self._by_name[row["log"]] = k

    @classmethod
    def read(cls, path: Path, required: tuple[str, ...], allowed: tuple[str, ...] | None = None) -> LogTable:
        if not path.is_file():
            raise UsageError(f"no such file: {path}")
        try:
            with path.open(newline="", encoding="utf-8-sig") as handle:
                reader = csv.DictReader(handle)
                columns = [c.strip() for c in reader.fieldnames or []]
                rows = [{(k or "").strip(): (v or "").strip() for k, v in row.items()} for row in reader]
        except (OSError, UnicodeDecodeError, csv.Error) as exc:
            raise UsageError(f"cannot read {path}: {exc}") from None
        missing = [c for c in ("log", *required) if c not in columns]
        if missing:
            have = ", ".join(columns) or "none"
            raise UsageError(f"{path} needs the column(s) {', '.join(missing)} (it has: {have})")
        if allowed is not None:
            unknown = [c for c in columns if c not in ("log", *allowed)]
            if unknown:
                raise UsageError(f"{path}: unknown column '{unknown[0]}' (known: log, {', '.join(allowed)})")
        return cls(path, [r for r in rows if r.get("log")])

    def _matches(self, log: Path) -> list[int]:
        target = log.resolve()
        names = [target.name] + ([Path(target.name).stem] if target.is_file() else [])
        return [k for k in (self._by_path.get(target), *(self._by_name.get(n) for n in names)) if k is not None]

    def _index(self, log: Path) -> int | None:
        found = self._matches(log)
        return max(found) if found else None

    def row_for(self, log: Path) -> dict[str, str] | None:
        """The last row that names the log (a later row corrects an earlier one)."""
        k = self._index(log)
        return None if k is None else self.rows[k]

    def unmatched(self, logs: list[Path]) -> list[str]:
        """Rows that name none of the logs (a typo in a table is worth a warning)."""
        used: set[int | None] = set()
        for log in logs:
            used.update(self._matches(log))
        return [row["log"] for k, row in enumerate(self.rows) if k not in used and not self._shadowed(k, used)]

    def _shadowed(self, k: int, used: set[int | None]) -> bool:
        """A row corrected by a later one for the same log is not a typo."""
        key = self.rows[k]["log"]
        return any(j is not None and j > k and self.rows[j]["log"] == key for j in used)
