"""Defaults shared by the analysis, the simulator's truth and the CLI (nothing heavy
imported, so that `inspectfly --help` stays quick)."""

from enum import StrEnum

BOUNCE_GAP_S = 0.05  # pulses no more than this apart are one impact (contract.md's --bounce-gap)


class TimeBase(StrEnum):
    """Which clock a log's samples are placed on (contract.md's `--time`)."""

    log = "log"  # the recorder's clock: at header stamps carried onto it where they are consistent
    header = "header"  # the messages' header stamps
    receive = "receive"  # the recorder's receive times as logged
