"""The exception families the readers catch, named once.

A damaged or unexpected file makes the libraries raise their own errors and plain
Python ones (a bad length is an IndexError or a struct.error, a bad string a
UnicodeError). The readers turn those into damage, a fallback or a skipped message,
and nothing else: the project's own errors (errors.py: InspectflyError) are none of
these families, so a MissingSignal or a UsageError raised inside a reader reaches the
CLI as itself, never as "damage".
"""

from __future__ import annotations

import functools
import importlib
import sqlite3
import struct
import zlib

#: what decoding bytes raises in Python and numpy (lz4 raises RuntimeError; a length
#: read from damage can ask for more memory than there is)
DECODE = (ValueError, KeyError, IndexError, TypeError, AttributeError, struct.error, UnicodeError, EOFError,
          OverflowError, NotImplementedError, AssertionError, RuntimeError, MemoryError, zlib.error)
#: reading the file itself (bz2 also raises OSError on bad data)
FILE = (OSError,)


def mcap_errors() -> tuple[type[Exception], ...]:
    """The mcap library's, its ROS decoders' and the codecs' errors (zstd's own, lz4's RuntimeError)."""
    from mcap.exceptions import McapError
    from zstandard import ZstdError

    return (*DECODE, *FILE, McapError, ZstdError, *_ros_decoder_errors())


@functools.cache
def _ros_decoder_errors() -> tuple[type[Exception], ...]:
    """mcap's ROS support packages build a decoder by parsing the schema's text (ROS 2:
    a vendored rosidl parser; ROS 1: genmsg, then genpy's generated Python, exec'd) and
    decode with it: a damaged schema raised their parsers' own exceptions (an
    InvalidFieldDefinition from a flipped byte: an internal error), a damaged ROS 1
    payload genpy's DeserializationError. Looked up where they live, vendored or (genpy
    first, as mcap_ros1 does) a ROS 1 install's; SyntaxError for the generated code."""
    found: list[type[Exception]] = [SyntaxError]
    for module, names in (("mcap_ros2._vendor.rosidl_adapter.parser", ("InvalidSpecification", "InvalidValue")),
                          ("genmsg", ("InvalidMsgSpec", "MsgGenerationException")),
                          ("genmsg.msg_loader", ("MsgNotFound",)),
                          ("genpy", ("MessageException",)),
                          ("mcap_ros1._vendor.genmsg", ("InvalidMsgSpec", "MsgGenerationException")),
                          ("mcap_ros1._vendor.genmsg.msg_loader", ("MsgNotFound",)),
                          ("mcap_ros1._vendor.genpy.message", ("MessageException",))):
        try:
            where = importlib.import_module(module)
        except ImportError:  # not installed, or moved in another version: its errors are not raised from there
            continue
        found += [cls for name in names if isinstance(cls := getattr(where, name, None), type)]
    return tuple(found)


def rosbags_errors() -> tuple[type[Exception], ...]:
    """rosbags' readers', deserialiser's and type system's errors, and SQLite's."""
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as Ros1ReaderError
    from rosbags.rosbag2 import ReaderError as Ros2ReaderError
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    return (*DECODE, *FILE, AnyReaderError, Ros1ReaderError, Ros2ReaderError, SerdeError, TypesysError, sqlite3.Error,
            *_apsw_errors())


def _apsw_errors() -> tuple[type[Exception], ...]:
    """rosbags ≥ 0.11 reads SQLite3 storage through apsw, whose errors are not
    sqlite3's (a flipped byte in a .db3: apsw.CorruptError part-way through reading)."""
    try:
        import apsw
    except ImportError:  # rosbags < 0.11 reads through sqlite3
        return ()
    return (apsw.Error,)


def codec_errors() -> tuple[type[Exception], ...]:
    """A chunk's decompression (zstd, lz4, zlib, bz2) and its bytes."""
    from zstandard import ZstdError

    return (*DECODE, *FILE, ZstdError)
