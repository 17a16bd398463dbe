"""The kernel channel filter (lcm_util.receive_only): a process gets the datagrams of its channels only."""

from __future__ import annotations

import select
import socket
import struct
import time

import pytest

from services.common import lcm_util


def _plain_receiver(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM, socket.IPPROTO_UDP)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    s.bind(("", port))
    s.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                 struct.pack("4sl", socket.inet_aton("239.255.76.67"), socket.INADDR_ANY))
    s.settimeout(0.3)
    return s


def test_filter_program_passes_exactly_the_listed_channels_on_a_real_socket():
    """Datagrams arrive at a plain socket with the program attached: the listed names pass, names that
    share a prefix with them do not, and a non-LCM datagram passes (fragments are not filtered)."""
    import ctypes

    lcm = pytest.importorskip("lcm")
    url = lcm_util.unique_test_url(7)
    port = int(url.split(":")[2].split("?")[0])
    rx = _plain_receiver(port)
    prog = lcm_util.channel_filter_program(["ATLAS_COMMAND", "A", "WALKING_PLAN"])
    arr = (ctypes.c_uint64 * len(prog))()
    for i, (code, jt, jf, k) in enumerate(prog):
        arr[i] = struct.unpack("=Q", struct.pack("=HBBI", code, jt, jf, k))[0]
    rx.setsockopt(socket.SOL_SOCKET, 26, struct.pack("HP", len(prog), ctypes.addressof(arr)))
    tx = lcm.LCM(url)
    names = ("ATLAS_COMMAND", "ATLAS_COMMANDX", "ATLAS_COMMAN", "B", "A", "AB", "WALKING_PLAN",
             "ATLAS_SENSORS")
    for ch in names:
        tx.publish(ch, b"x" * 100)
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raw.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 0)
    raw.sendto(b"not an LCM datagram", ("239.255.76.67", port))
    got = []
    try:
        while True:
            d = rx.recv(4096)
            got.append(d[8 : d.index(b"\0", 8)].decode() if d[:4] == b"LC02" else d.decode())
    except TimeoutError:
        pass
    assert got == ["ATLAS_COMMAND", "A", "WALKING_PLAN", "not an LCM datagram"]


def test_receive_only_on_an_lcm_instance_keeps_its_channels_and_drops_the_rest():
    lcm = pytest.importorskip("lcm")
    url = lcm_util.unique_test_url(11)
    rx, tx = lcm.LCM(url), lcm.LCM(url)
    got = []
    rx.subscribe("ATLAS_STATE", lambda c, d: got.append(c))
    assert lcm_util.receive_only(rx, url, ["ATLAS_STATE"])
    for ch in ("ATLAS_SENSORS", "ATLAS_STATE", "ATLAS_GROUND_TRUTH", "ATLAS_STATE"):
        tx.publish(ch, b"y" * 50)
    t_end = time.monotonic() + 1.0
    while len(got) < 2 and time.monotonic() < t_end:
        if select.select([rx.fileno()], [], [], 0.1)[0]:
            rx.handle()
    assert got == ["ATLAS_STATE", "ATLAS_STATE"]
    # A second instance on the same port in this process: refused (it would lose its channels).
    other = lcm.LCM(url)
    other.subscribe("X", lambda c, d: None)
    assert not lcm_util.receive_only(other, url, ["X"])
