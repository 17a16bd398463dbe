"""A batch receiver for LCM's UDP multicast traffic, for the processes that only observe it
(the monitor, the logger).

An LCM subscriber is woken once per datagram; at 1 kHz with five channels that is 5000 wake-ups a
second, each costing an observer 20-30 us on this virtual machine whether it does anything with
the message or not. `BatchReceiver` joins the same multicast group with its own socket, lets the
kernel stamp every datagram with its arrival time (SO_TIMESTAMPNS), and is drained every few
milliseconds: one wake-up per batch, and arrival times as exact as a per-datagram wake-up would
give (more exact: they do not include the observer's own scheduling delay).

Datagrams are parsed as LCM's UDP multicast protocol describes them: a small message is
"LC02", sequence number, channel (NUL-terminated), payload; a fragmented one is "LC03", sequence
number, payload size, fragment offset, fragment number, fragment count, with the channel in front
of fragment 0's payload. Malformed datagrams and fragments of messages that never complete are
counted, never raised.
"""

from __future__ import annotations

import os
import re
import select
import socket
import struct
import time
from collections.abc import Iterator

from services.common import lcm_util

MAGIC_SHORT = 0x4C433032  # "LC02"
MAGIC_LONG = 0x4C433033  # "LC03"
_SHORT = struct.Struct(">II")
_LONG = struct.Struct(">IIIIHH")
_TIMESPEC = struct.Struct("@ll")
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
_SO_RXQ_OVFL = getattr(socket, "SO_RXQ_OVFL", 40)  # Linux: datagrams the full receive queue dropped
_U32 = struct.Struct("@I")
_MAX_DATAGRAM = 65536
_MAX_PARTIAL = 16  # fragmented messages being reassembled at once; older ones are dropped
OPEN_FDS: set[int] = set()  # this process's BatchReceiver sockets (lcm_util.receive_only skips them)


def parse_url(url: str | None) -> tuple[str, int, int]:
    """(group, port, receive buffer bytes) of a udpm URL (lcm_util.resolve_url's default if None)."""
    url = lcm_util.resolve_url(url)
    m = re.match(r"udpm://([^:/?]+):(\d+)(\?.*)?$", url)
    if m is None:
        raise ValueError(f"not a udpm URL: {url}")
    rbuf = re.search(r"recv_buf_size=(\d+)", m.group(3) or "")
    return m.group(1), int(m.group(2)), int(rbuf.group(1)) if rbuf else 4 * 1024 * 1024


class BatchReceiver:
    """Receive every LCM message on a udpm URL with its kernel arrival time.

        rx = BatchReceiver(url)
        for t_arrival_s, channel, data in rx.drain():   # non-blocking: what is queued now
            ...
        rx.wait(0.005)                                   # sleep until data or the timeout

    `t_arrival_s` is CLOCK_REALTIME seconds (time.time()'s clock). With `channels`, the kernel drops
    every other channel's datagrams (lcm_util's channel filter; ATLAS_LCM_FILTER=0 turns it off)."""

    def __init__(self, url: str | None = None, channels=None):
        group, port, rbuf = parse_url(url)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        if hasattr(socket, "SO_REUSEPORT"):
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rbuf)
        s.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
        try:
            s.setsockopt(socket.SOL_SOCKET, _SO_RXQ_OVFL, 1)
        except OSError:
            pass  # not Linux: drops go uncounted
        s.bind(("", port))
        mreq = struct.pack("=4s4s", socket.inet_aton(group), socket.inet_aton("0.0.0.0"))
        s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)
        s.setblocking(False)
        self.filtered = False
        self.channels = frozenset(channels) if channels is not None else None
        if channels is not None and os.environ.get("ATLAS_LCM_FILTER", "1") != "0":
            lcm_util.attach_channel_filter(s, channels)
            self.filtered = True
        self.sock = s
        OPEN_FDS.add(s.fileno())
        self._cmsg_len = socket.CMSG_SPACE(_TIMESPEC.size) + socket.CMSG_SPACE(_U32.size)
        self._partial: dict[tuple, list] = {}  # (sender, seqno) -> [channel, buffer, fragments left]
        # kernel_drops: datagrams lost to a full receive buffer
        self.counters = {"datagrams": 0, "messages": 0, "malformed": 0, "fragments_dropped": 0,
                         "other_channels": 0, "kernel_drops": 0}

    def fileno(self) -> int:
        return self.sock.fileno()

    def wait(self, timeout_s: float) -> bool:
        """Block until a datagram is queued or timeout_s passes; True if one is queued."""
        r, _, _ = select.select([self.sock], [], [], timeout_s)
        return bool(r)

    def drain(self, limit: int = 100_000) -> Iterator[tuple[float, str, bytes]]:
        """Every message queued now (at most `limit` of them), in arrival order; with `channels`,
        only theirs (the kernel filter lets fragments of every channel through: they are dropped
        here once reassembled, counted as other_channels)."""
        recvmsg, cl, wanted = self.sock.recvmsg, self._cmsg_len, self.channels
        n = 0
        while n < limit:
            try:
                data, anc, _flags, addr = recvmsg(_MAX_DATAGRAM, cl)
            except BlockingIOError:
                return
            self.counters["datagrams"] += 1
            t = _arrival(anc, self.counters)
            msg = self._parse(data, addr)
            if msg is None:
                continue
            if wanted is not None and msg[0] not in wanted:
                self.counters["other_channels"] += 1
                continue
            self.counters["messages"] += 1
            n += 1
            yield t, msg[0], msg[1]

    def _parse(self, data: bytes, addr) -> tuple[str, bytes] | None:
        if len(data) < 8:
            self.counters["malformed"] += 1
            return None
        magic, seqno = _SHORT.unpack_from(data)
        if magic == MAGIC_SHORT:
            end = data.find(b"\0", 8)
            if end < 0:
                self.counters["malformed"] += 1
                return None
            return data[8:end].decode("utf-8", "replace"), data[end + 1 :]
        if magic != MAGIC_LONG or len(data) < _LONG.size:
            self.counters["malformed"] += 1
            return None
        _, seqno, size, offset, frag_no, n_frags = _LONG.unpack_from(data)
        key = (addr, seqno)
        body = data[_LONG.size :]
        if frag_no == 0:
            end = body.find(b"\0")
            if end < 0:
                self.counters["malformed"] += 1
                return None
            if len(self._partial) >= _MAX_PARTIAL:  # the oldest incomplete message is lost
                self._partial.pop(next(iter(self._partial)))
                self.counters["fragments_dropped"] += 1
            self._partial[key] = [body[:end].decode("utf-8", "replace"), bytearray(size), n_frags]
            body = body[end + 1 :]
        part = self._partial.get(key)
        if part is None or offset + len(body) > len(part[1]):
            self.counters["fragments_dropped"] += 1
            return None
        part[1][offset : offset + len(body)] = body
        part[2] -= 1
        if part[2] > 0:
            return None
        del self._partial[key]
        return part[0], bytes(part[1])

    def close(self) -> None:
        OPEN_FDS.discard(self.sock.fileno())
        self.sock.close()


class BatchedLcm:
    """The subscribe / handle_timeout / publish face of an lcm.LCM for a node whose inputs may wait a
    few milliseconds (the planner): messages are read from a BatchReceiver, filtered to the subscribed
    channels, every `batch_ms`, instead of one wake-up per datagram. Publishing goes through `lc`.

    handle_timeout(ms) sleeps min(batch_ms, ms), then calls the handlers of everything queued, in
    arrival order, and returns how many it handled. Subscriptions are fixed at the first call."""

    def __init__(self, lc, url: str | None, batch_ms: float = 2.0):
        self.lc, self.url, self.batch_s = lc, url, batch_ms * 1e-3
        self._handlers: dict[str, list] = {}
        self.rx: BatchReceiver | None = None
        self.last_arrival_s = 0.0  # kernel arrival time of the message being handled

    def subscribe(self, channel: str, handler) -> None:
        if self.rx is not None:
            raise RuntimeError("BatchedLcm: subscribe before the first handle_timeout")
        if re.escape(channel) != channel:
            raise ValueError(f"BatchedLcm: exact channel names only, not {channel!r}")
        self._handlers.setdefault(channel, []).append(handler)

    def publish(self, channel: str, data: bytes) -> None:
        self.lc.publish(channel, data)

    def handle_timeout(self, timeout_ms: float) -> int:
        if self.rx is None:
            self.rx = BatchReceiver(self.url, channels=list(self._handlers))
        time.sleep(min(self.batch_s, max(timeout_ms, 0) * 1e-3))
        n = 0
        for t, channel, data in self.rx.drain():  # only the subscribed channels (BatchReceiver)
            self.last_arrival_s = t
            for h in self._handlers[channel]:
                h(channel, data)
            n += 1
        return n

    def close(self) -> None:
        if self.rx is not None:
            self.rx.close()


def _arrival(anc, counters: dict) -> float:
    """The kernel's arrival time from the ancillary data; updates counters["kernel_drops"]."""
    t = None
    for level, kind, payload in anc:
        if level != socket.SOL_SOCKET:
            continue
        if kind == _SO_TIMESTAMPNS and len(payload) >= _TIMESPEC.size:
            sec, nsec = _TIMESPEC.unpack_from(payload)
            t = sec + nsec * 1e-9
        elif kind == _SO_RXQ_OVFL and len(payload) >= _U32.size:
            counters["kernel_drops"] = _U32.unpack_from(payload)[0]  # cumulative since the socket opened
    if t is None:
        t = time.time()  # no kernel stamp (not expected on Linux): the drain time
    return t
