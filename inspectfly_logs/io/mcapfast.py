"""The MCAP fast path: messages located through the chunk and message indexes, and
fixed-layout messages (layouts.py: ROS 2 CDR or ROS 1) decoded in bulk with numpy,
one chunk at a time.

For each chunk holding a wanted channel, the channel's message index gives the log
times and the offsets of its messages in the decompressed chunk; the payloads are
viewed in place through their layout.
"""

from __future__ import annotations

import struct
import zlib
from typing import Any, BinaryIO

import numpy as np

from .families import codec_errors
from .layouts import LayoutError, decode_in_buffer, join_blocks


class BadChunk(ValueError):
    """A chunk that fails its CRC or does not decompress: skipped, the rest still read."""


def _chunk_records(fh: BinaryIO, index: Any) -> np.ndarray:
    fh.seek(index.chunk_start_offset)
    raw = fh.read(index.chunk_length)
    if len(raw) < index.chunk_length or raw[0] != 0x06:
        raise LayoutError("chunk record not where its index says")
    (crc,) = struct.unpack_from("<I", raw, 9 + 8 + 8 + 8)
    pos = 9 + 8 + 8 + 8 + 4
    (clen,) = struct.unpack_from("<I", raw, pos)
    pos += 4 + clen
    (rlen,) = struct.unpack_from("<Q", raw, pos)
    data = raw[pos + 8: pos + 8 + rlen]
    try:
        if index.compression == "zstd":
            import zstandard

            data = zstandard.ZstdDecompressor().decompress(data, max_output_size=index.uncompressed_size)
        elif index.compression == "lz4":
            import lz4.frame

            data = lz4.frame.decompress(data)
        elif index.compression:
            raise LayoutError(f"unknown compression {index.compression!r}")
    except LayoutError:
        raise
    except codec_errors() as exc:  # the codecs' own errors: a damaged chunk
        raise BadChunk(f"chunk at byte {index.chunk_start_offset} does not decompress ({exc})") from None
    if crc and zlib.crc32(data) != crc:
        raise BadChunk(f"chunk at byte {index.chunk_start_offset} fails its CRC")
    return np.frombuffer(data, dtype=np.uint8)


def _message_index(fh: BinaryIO, offset: int) -> tuple[np.ndarray, np.ndarray]:
    fh.seek(offset)
    head = fh.read(9)
    if len(head) < 9 or head[0] != 0x07:
        raise LayoutError("message index not where the chunk index says")
    (length,) = struct.unpack("<Q", head[1:])
    body = fh.read(length)
    (nbytes,) = struct.unpack_from("<I", body, 2)
    pairs = np.frombuffer(body, dtype="<u8", count=nbytes // 8, offset=6).reshape(-1, 2)
    return pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)


def first_payload(fh: BinaryIO, summary: Any, channels: list[int]) -> tuple[bytes, int] | None:
    """The payload of the earliest message of `channels` in the chunk where they begin,
    and its channel: one chunk decompressed, one message index read."""
    held = [(index.message_start_time, k, cid) for k, index in enumerate(summary.chunk_indexes)
            for cid in channels if cid in index.message_index_offsets]
    for _, k, cid in sorted(held):
        index = summary.chunk_indexes[k]
        times, offsets = _message_index(fh, index.message_index_offsets[cid])
        if offsets.size == 0:
            continue
        records = _chunk_records(fh, index)
        at = int(offsets[int(np.argmin(times))])
        if at + 9 + 22 > records.size or records[at] != 0x05:
            raise LayoutError("message not where its index says")
        (length,) = struct.unpack("<Q", records[at + 1 : at + 9].tobytes())
        if length < 22 or at + 9 + length > records.size:
            raise LayoutError("a message runs past its chunk")
        return records[at + 9 + 22 : at + 9 + length].tobytes(), cid
    return None


def read_channels(fh: BinaryIO, summary: Any, channels: dict[int, tuple[str, str]],
                  fields: dict[int, list[str]] | None = None, bad: list[str] | None = None
                  ) -> dict[int, tuple[np.ndarray, dict[str, np.ndarray]]]:
    """For each channel id (→ its type name and message encoding): log times and its
    messages' fields (only those asked for, else all) as float64 columns, in time
    order, decoded chunk by chunk so that no more than one chunk's bytes are held.
    Where the summary counts a channel's messages, its columns are allocated once and
    filled in place (no copy to join the chunks: a long log's peak memory halves).
    A chunk that fails its CRC or decompression is skipped, and said in `bad`."""
    stats = getattr(summary, "statistics", None)
    counts = dict(getattr(stats, "channel_message_counts", None) or {})
    filled: dict[int, _Filled] = {c: _Filled(counts[c]) for c in channels if counts.get(c)}
    parts: dict[int, list[tuple[np.ndarray, dict[str, np.ndarray]]]] = {c: [] for c in channels}
    for index in summary.chunk_indexes:
        here = [c for c in channels if c in index.message_index_offsets]
        if not here:
            continue
        try:
            records = _chunk_records(fh, index)
        except BadChunk as exc:
            if bad is None:
                raise
            bad.append(str(exc))
            continue
        for cid in here:
            times, offsets = _message_index(fh, index.message_index_offsets[cid])
            if offsets.size == 0:
                continue
            lens = records[(offsets + 1)[:, None] + np.arange(8)].copy().view("<u8").ravel().astype(np.int64)
            starts = offsets + 9 + 22  # opcode, length; channel, sequence, log and publish time
            type_name, encoding = channels[cid]
            cols = decode_in_buffer(type_name, records, starts, lens - 22, (fields or {}).get(cid), encoding)
            if cid in filled and filled[cid].add(times, cols):
                continue
            if cid in filled:  # more messages than the summary counted: join blocks instead
                parts[cid].append(filled.pop(cid).block())
            parts[cid].append((times, cols))
    out = join_blocks({c: parts[c] for c in parts if c not in filled})
    for cid, acc in filled.items():
        if acc.n:
            out[cid] = join_blocks({cid: [acc.block()]})[cid] if acc.unsorted else acc.block()
    return out


class _Filled:
    """A channel's columns, allocated for the messages the summary counts, filled in place."""

    def __init__(self, size: int) -> None:
        self.size, self.n, self.unsorted = size, 0, False
        self.times = np.empty(size, dtype=np.int64)
        self.cols: dict[str, np.ndarray] = {}

    def add(self, times: np.ndarray, cols: dict[str, np.ndarray]) -> bool:
        """Take a chunk's messages; False (nothing taken) if they do not fit."""
        k = times.size
        if self.n + k > self.size:
            return False
        if self.n and times.size and times[0] < self.times[self.n - 1]:
            self.unsorted = True
        self.times[self.n : self.n + k] = times
        for name, values in cols.items():
            if name not in self.cols:
                self.cols[name] = np.empty(self.size)
            self.cols[name][self.n : self.n + k] = values
        self.n += k
        if k > 1 and np.any(np.diff(times) < 0):
            self.unsorted = True
        return True

    def block(self) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        n = self.n
        return self.times[:n], {name: v[:n] for name, v in self.cols.items()}
