"""A strict reader and writer of LCM log files (the format lcm-logger writes).

Each event is: sync word 0xEDA1DA01 (uint32), event number (int64), timestamp (int64, the
logger's receive wall time [us]), channel length (int32), data length (int32), channel bytes,
data bytes -- all big-endian. Unlike lcm.EventLog, which stops silently at a truncated tail,
this reader raises LogError naming the byte offset of the bad event, so a damaged log is never
mistaken for a short run.
"""

from __future__ import annotations

import mmap
import struct
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path


class LogError(RuntimeError):
    """A log that cannot be read (truncated or corrupt): the message names the byte offset."""


SYNC = 0xEDA1DA01
_HEADER = struct.Struct(">IqqII")  # sync, event number, timestamp [us], channel len, data len
HEADER_SIZE = _HEADER.size  # 28 bytes
MAX_CHANNEL_LEN = 256  # LCM's own limit on channel names [bytes]
MAX_DATA_LEN = 1 << 28  # larger than any message here: a bigger length means a corrupt header [bytes]

__all__ = ["Event", "LogError", "read_events", "write_events", "HEADER_SIZE", "SYNC"]


@dataclass(frozen=True)
class Event:
    offset: int  # byte offset of the event's sync word in the file
    eventnum: int
    timestamp_us: int  # logger receive time, wall clock [us]
    channel: str
    data: bytes


def read_events(path: str | Path, strict: bool = True) -> Iterator[Event]:
    """Yield every event of the log in file order.

    Raises LogError (message names the file and the byte offset) on a bad sync word, an
    impossible length, or an event cut short by the end of the file. With strict=False a
    truncated *last* event is dropped instead (a log still being written), but a bad sync word
    in the middle is always an error.
    """
    path = Path(path)
    if not path.exists():
        raise LogError(f"{path}: no such log")
    size = path.stat().st_size
    if size == 0:
        return
    with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
        off = 0
        n = 0
        while off < size:
            if size - off < HEADER_SIZE:
                if not strict:
                    return
                raise LogError(
                    f"{path}: truncated event header at byte offset {off} (event #{n}): "
                    f"{size - off} of {HEADER_SIZE} header bytes present"
                )
            sync, eventnum, ts, chlen, datalen = _HEADER.unpack_from(mm, off)
            if sync != SYNC:
                raise LogError(
                    f"{path}: bad sync word 0x{sync:08x} at byte offset {off} (event #{n}; expected "
                    f"0x{SYNC:08X}): the log is corrupt here"
                )
            if not (0 < chlen <= MAX_CHANNEL_LEN) or datalen > MAX_DATA_LEN:
                raise LogError(
                    f"{path}: corrupt header at byte offset {off} (event #{n}): channel length {chlen}, "
                    f"data length {datalen}"
                )
            end = off + HEADER_SIZE + chlen + datalen
            if end > size:
                if not strict:
                    return
                raise LogError(
                    f"{path}: truncated event at byte offset {off} (event #{n}): needs {end - off} bytes, "
                    f"only {size - off} remain"
                )
            p = off + HEADER_SIZE
            try:
                channel = mm[p : p + chlen].decode("utf-8")
            except UnicodeDecodeError as e:
                raise LogError(f"{path}: corrupt channel name at byte offset {off} (event #{n}): {e}") from e
            yield Event(off, eventnum, ts, channel, mm[p + chlen : end])
            off = end
            n += 1


class LogWriter:
    """Appends events to an LCM log file, event numbers from 0 in the order written."""

    def __init__(self, path: str | Path):
        self.f = open(path, "wb")  # noqa: SIM115 - closed by close()
        self.n = 0
        self.bytes = 0

    def write(self, timestamp_us: int, channel: str, data: bytes) -> None:
        ch = channel.encode("utf-8")
        self.f.write(_HEADER.pack(SYNC, self.n, int(timestamp_us), len(ch), len(data)))
        self.f.write(ch)
        self.f.write(data)
        self.n += 1
        self.bytes += len(data)

    def flush(self) -> None:
        self.f.flush()

    def close(self) -> None:
        self.f.close()


def write_events(path: str | Path, events) -> None:
    """Write (timestamp_us, channel, data) tuples as an LCM log (for tests and log filters)."""
    w = LogWriter(path)
    try:
        for ts, channel, data in events:
            w.write(ts, channel, data)
    finally:
        w.close()
