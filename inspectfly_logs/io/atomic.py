"""Output files appear whole or not at all: write beside, then rename."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO


def atomic_write(path: Path, write: Callable[[IO], None], binary: bool = False) -> None:
    """Write a file through a temporary file in the same folder, then rename."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".part", dir=path.parent)
    try:
        with (os.fdopen(fd, "wb") if binary else os.fdopen(fd, "w", encoding="utf-8", newline="")) as handle:
            write(handle)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: Path, text: str) -> None:
    def write(handle: IO) -> None:
        handle.write(text)

    atomic_write(path, write)


def writes_into(target: Path, log: Path) -> bool:
    """Never a write to an input: `target` is the log itself, or inside a bag directory."""
    t, source = Path(target).resolve(), Path(log).resolve()
    return t == source or (source.is_dir() and t.is_relative_to(source))
