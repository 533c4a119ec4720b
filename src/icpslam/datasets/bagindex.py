"""Opening a bag for the bag readers (:mod:`rosbag2d`, :mod:`rosbag`): a ROS 1 bag whose index is missing or
damaged is read by scanning its chunks, as ``rosbag reindex`` does; every other failure is one line naming why.

A ROS 1 bag (format 2.0) is a header record, then chunk records (each holding connection and message records,
possibly bz2 / lz4 compressed) with their index records, and at the end -- written when the recording stops -- the
connection and chunk-info records that readers use as the index. A recording that was cut off (a full disk, a
crash, a copy that stopped early) has no usable index, although every whole chunk before the cut still holds its
messages. :func:`reindexed_copy` walks the records from the start, keeps the messages of every whole chunk and
writes them into an indexed copy in a temporary folder, which :func:`open_bag` opens and removes at once (the open
file stays readable; nothing is left behind, even if the process is killed).
"""

from __future__ import annotations

import mmap
import shutil
import struct
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from icpslam.errors import DataFormatError, brief

_U32 = struct.Struct("<I")
_OP_MSGDATA, _OP_CHUNK, _OP_CONNECTION = 2, 5, 7
_INDEX_PROBLEMS = ("not indexed", "index looks damaged")


def index_damaged(exc: BaseException) -> bool:
    """Whether the bag reader failed on the index of a ROS 1 bag (rather than on the bag itself)."""
    text = str(exc).lower()
    return any(p in text for p in _INDEX_PROBLEMS)


def bag_problem(exc: BaseException) -> str:
    """Why a bag could not be opened, in one line (a reader error's own message can be empty or span lines)."""
    text = brief(exc)
    if index_damaged(exc):
        return f"{text} (the index written when a recording ends is missing or damaged: was the recording cut off?)"
    return text


@dataclass(frozen=True)
class Reindexed:
    """An indexed copy of a bag whose index was unusable: where it is and what was recovered."""

    path: Path
    messages: int
    chunks: int
    lost_bytes: int
    """Bytes after the last whole chunk (a cut-off chunk, or the damaged index)."""

    def note(self, source: Path) -> str:
        return (
            f"{source}: the bag's index is missing or damaged; {self.messages} messages of {self.chunks} whole "
            f"chunks recovered by scanning the chunks (as rosbag reindex does), {self.lost_bytes} bytes after them "
            "not readable"
        )


def _fields(blob: bytes) -> dict[str, bytes]:
    out: dict[str, bytes] = {}
    pos = 0
    while pos + 4 <= len(blob):
        (size,) = _U32.unpack_from(blob, pos)
        field = blob[pos + 4 : pos + 4 + size]
        if len(field) != size or b"=" not in field:
            raise ValueError("malformed header field")
        name, _, value = field.partition(b"=")
        out[name.decode("ascii", "replace")] = value
        pos += 4 + size
    return out


def _records(buf: Any, pos: int) -> Iterator[tuple[dict[str, bytes], bytes, int]]:
    """(header fields, data, end offset) of each whole record from ``pos``; stops at the first incomplete one."""
    end = len(buf)
    while pos + 4 <= end:
        (hlen,) = _U32.unpack_from(buf, pos)
        if pos + 8 + hlen > end:
            return
        try:
            header = _fields(bytes(buf[pos + 4 : pos + 4 + hlen]))
        except ValueError:
            return
        (dlen,) = _U32.unpack_from(buf, pos + 4 + hlen)
        start = pos + 8 + hlen
        if start + dlen > end:
            return
        yield header, bytes(buf[start : start + dlen]), start + dlen
        pos = start + dlen


def reindexed_copy(path: Path, folder: Path) -> Reindexed:
    """Scan the chunks of the ROS 1 bag ``path`` and write their messages into ``folder/reindexed.bag``."""
    from rosbags.rosbag1 import Writer  # lazy: rosbags is imported only by the bag readers
    from rosbags.rosbag1.reader import decompressors
    from rosbags.typesys.msg import normalize_msgtype

    with open(path, "rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as buf:
        magic = buf.readline()
        if not magic.startswith(b"#ROSBAG V2.0"):
            raise DataFormatError(path, None, "not a ROS 1 bag (version 2.0): its first line is not #ROSBAG V2.0")
        target = folder / "reindexed.bag"
        connections: dict[int, Any] = {}
        messages = chunks = 0
        last_end = len(magic)
        with Writer(target) as writer:
            for header, data, end in _records(buf, len(magic)):
                if header.get("op") != bytes([_OP_CHUNK]):
                    continue
                try:
                    inner = decompressors[header["compression"].decode()](data)
                except Exception:  # a cut or corrupt chunk: the recovery ends at the last whole one
                    break
                for rec, payload, _ in _records(inner, 0):
                    op = rec.get("op")
                    if op == bytes([_OP_CONNECTION]):
                        conn = _U32.unpack(rec["conn"])[0]
                        if conn in connections:
                            continue
                        info = _fields(payload)
                        latching = info.get("latching")
                        connections[conn] = writer.add_connection(
                            rec["topic"].decode(), normalize_msgtype(info["type"].decode()),
                            msgdef=info["message_definition"].decode(), md5sum=info["md5sum"].decode(),
                            callerid=info["callerid"].decode() if "callerid" in info else None,
                            latching=int(latching) if latching else None,
                        )  # fmt: skip
                    elif op == bytes([_OP_MSGDATA]):
                        conn = _U32.unpack(rec["conn"])[0]
                        if conn not in connections:
                            continue
                        sec, nsec = struct.unpack("<II", rec["time"])
                        writer.write(connections[conn], sec * 1_000_000_000 + nsec, payload)
                        messages += 1
                chunks += 1
                last_end = end
        lost = len(buf) - last_end
    return Reindexed(target, messages, chunks, lost)


def open_bag(paths: list[Path], typestore: Any, source: Path) -> tuple[Any, str | None]:
    """An open ``rosbags`` AnyReader of the bag, and a note when its index had to be rebuilt (see the module
    docstring); a bag that cannot be read is a DataFormatError naming ``source`` and why, in one line."""
    from rosbags.highlevel import AnyReader  # lazy: rosbags is imported only by the bag readers

    try:
        reader = AnyReader(paths, default_typestore=typestore)
        reader.open()
        return reader, None
    except Exception as exc:  # rosbags raises its own error types for unreadable bags
        if not (len(paths) == 1 and paths[0].suffix == ".bag" and index_damaged(exc)):
            raise DataFormatError(source, None, f"cannot open bag: {bag_problem(exc)}") from None
        problem = bag_problem(exc)
    folder = Path(tempfile.mkdtemp(prefix="icpslam-reindex-"))
    try:
        try:
            fixed = reindexed_copy(paths[0], folder)
        except DataFormatError:
            raise
        except Exception as exc:
            raise DataFormatError(source, None, f"cannot open bag: {problem}; scanning its chunks failed too: "
                                  f"{brief(exc)}") from None  # fmt: skip
        if fixed.messages == 0:
            raise DataFormatError(source, None, f"cannot open bag: {problem}; no whole chunk with messages found")
        reader = AnyReader([fixed.path], default_typestore=typestore)
        reader.open()  # the copy is removed below; the reader keeps its open file
        return reader, fixed.note(source)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
