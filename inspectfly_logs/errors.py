"""One small error hierarchy; the CLI turns each into its exit code and one line."""

from __future__ import annotations


class InspectflyError(Exception):
    """A known failure, with the contract's exit code."""

    exit_code = 1


class UsageError(InspectflyError):
    """Bad flags or values, a missing path, a bad vehicle file, no mass."""

    exit_code = 2


class UnreadableLog(InspectflyError):
    """Not a single valid record could be parsed. `reason`: why, without the path (what
    a caller trying another way reports)."""

    exit_code = 3

    def __init__(self, message: str, reason: str | None = None) -> None:
        super().__init__(message)
        self.reason = reason if reason is not None else message


class MissingSignal(InspectflyError):
    """A log, but without a usable force signal (none, or several candidates)."""

    exit_code = 4
