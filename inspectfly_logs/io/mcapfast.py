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
    except Exception as exc:  # noqa: BLE001 - the codecs' own errors: a damaged chunk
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


def read_channels(fh: BinaryIO, summary: Any, channels: dict[int, tuple[str, str]],
                  fields: dict[int, list[str]] | None = None, bad: list[str] | None = None
                  ) -> dict[int, tuple[np.ndarray, dict[str, np.ndarray]]]:
    """For each channel id (→ its type name and message encoding): log times and its
    messages' fields (only those asked for, else all) as float64 columns, in time
    order, decoded chunk by chunk so that no more than one chunk's bytes are held.
    A chunk that fails its CRC or decompression is skipped, and said in `bad`."""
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
            parts[cid].append((times, cols))
    return join_blocks(parts)
