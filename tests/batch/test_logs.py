"""Which logs a batch's paths name, and the per-log tables."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from inspectfly_logs.batch.logs import LogTable, find_logs, log_names
from inspectfly_logs.errors import UsageError


def test_directories_are_searched_and_a_bag_directory_is_one_log(mixed_dir: Path) -> None:
    logs = find_logs([str(mixed_dir)])
    names = sorted(log_names(logs).values())
    assert names == ["damaged.mcap", "site_b/cardboard_bounce.csv", "site_b/wood_bounce_ros2", "wood_bounce.mcap"]
    # the bag's own storage file is not a log of its own, nor are the truth, vehicle and text files
    assert not any(p.suffix == ".db3" for p in logs)


def test_globs_explicit_files_and_duplicates(mixed_dir: Path) -> None:
    glob = str(mixed_dir / "**" / "*.csv")
    logs = find_logs([glob, str(mixed_dir / "site_b" / "cardboard_bounce.csv"), str(mixed_dir / "notes.txt")])
    assert [p.name for p in logs] == ["cardboard_bounce.csv", "notes.txt"]  # named explicitly: a row of its own


def test_paths_that_name_nothing_are_usage_errors(tmp_path: Path) -> None:
    with pytest.raises(UsageError, match="no such file"):
        find_logs([str(tmp_path / "missing.bag")])
    with pytest.raises(UsageError, match="no file matches"):
        find_logs([str(tmp_path / "*.mcap")])


def test_skipped_paths_are_never_logs(mixed_dir: Path) -> None:
    logs = find_logs([str(mixed_dir)], skip=[mixed_dir / "site_b"])
    assert sorted(p.name for p in logs) == ["damaged.mcap", "wood_bounce.mcap"]


def test_a_table_matches_by_path_or_name(mixed_dir: Path, tmp_path: Path) -> None:
    table_path = tmp_path / "labels.csv"
    rel = os.path.relpath(mixed_dir / "wood_bounce.mcap", tmp_path)
    table_path.write_text(f"log,material\n{rel},wood\ncardboard_bounce,cardboard\nwood_bounce_ros2.mcap,x\n"
                          "wood_bounce_ros2,concrete\nwood_bounce_ros2,wood\n")
    table = LogTable.read(table_path, ("material",))
    logs = find_logs([str(mixed_dir)])
    by_name = {p.name: (table.row_for(p) or {}).get("material") for p in logs}
    assert by_name == {"damaged.mcap": None, "cardboard_bounce.csv": "cardboard", "wood_bounce_ros2": "wood",
                       "wood_bounce.mcap": "wood"}  # a later row corrects an earlier one
    assert table.unmatched(logs) == ["wood_bounce_ros2.mcap"]


def test_a_table_without_its_columns_is_a_usage_error(tmp_path: Path) -> None:
    path = tmp_path / "labels.csv"
    path.write_text("file,label\na,b\n")
    with pytest.raises(UsageError, match="needs the column"):
        LogTable.read(path, ("material",))
    path.write_text("log,mass,colour\na,2,red\n")
    with pytest.raises(UsageError, match="unknown column 'colour'"):
        LogTable.read(path, (), ("mass",))
