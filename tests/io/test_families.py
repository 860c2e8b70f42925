"""The readers catch the libraries' exception families only: the project's own errors
raised inside a reader reach the caller as themselves, never as damage."""

from __future__ import annotations

import pytest
from conftest import FIXTURES

from inspectfly_logs.errors import MissingSignal, UnreadableLog, UsageError
from inspectfly_logs.io import choose_signals, open_log, read_flight, rosbase


@pytest.mark.parametrize("log", ["wood_bounce.mcap", "wood_bounce.bag", "wood_bounce_ros2"])
@pytest.mark.parametrize("error", [UsageError, MissingSignal])
def test_our_own_error_inside_a_reader_is_not_damage(monkeypatch, log, error):
    def add(self, topic, msg, stamp, header=None):
        raise error("raised inside the reader")

    monkeypatch.setattr(rosbase.Collector, "add", add)  # the message-by-message path
    reader = open_log(FIXTURES / log, time="header")  # header time: the library path, message by message
    with pytest.raises(error, match="raised inside the reader"):
        read_flight(reader, choose_signals(reader, {}))
    assert not any("damage" in w for w in reader.warnings)


def test_an_unreadable_log_says_why(tmp_path):
    bad = tmp_path / "x.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + b"\x00" * 64)
    with pytest.raises(UnreadableLog) as info:
        open_log(bad)
    assert info.value.reason and str(bad) not in info.value.reason
