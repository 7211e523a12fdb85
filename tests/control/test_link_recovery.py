"""The link recovers from any byte stream: stray and oversized headers resync at once, a header
whose payload never comes expires, TCP clients do not inherit each other's garbage, and a host
that stops reading cannot block the device (its link watchdog fires). Then a handshake succeeds
within one handshake timeout, on the pty and on the TCP transport."""

from __future__ import annotations

import random
import socket
import struct
import threading
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from visgrasp.control import protocol as P
from visgrasp.control.emulator import GloveDevice, serve_connection
from visgrasp.control.sim import GloveWorld, default_capabilities
from visgrasp.control.types import Command, CommandMode, Fault, GloveState, Lifecycle, Phase

HELLO = P.encode(P.Hello(1, 1, 100), 77)


def header(mtype: int, length: int, version: int = 1, seq: int = 0) -> bytes:
    return struct.pack("<2sBBHH", P.SOF, version, mtype, seq, length)


def device() -> GloveDevice:
    caps = default_capabilities()
    return GloveDevice(GloveWorld(None, caps, 0), caps)


def hello_acks(dev: GloveDevice, data: bytes, now: float) -> list[P.Frame]:
    return [
        f for f in P.FrameDecoder().feed(dev.receive(data, now)) if f.type == P.MsgType.HELLO_ACK
    ]


# -- the decoder ------------------------------------------------------------------------------


def test_the_issue_stray_header_resyncs_at_once():
    # a5 5a 01 02 00 00 00 04: a COMMAND announcing 1024 bytes; no COMMAND is longer than 131.
    stray = bytes.fromhex("a55a010200000004")
    dec = P.FrameDecoder()
    frames = dec.feed(stray + HELLO, now=0.0)
    assert [f.seq for f in frames] == [77]
    assert dec.length_errors == 1 and dec.buffered == 0
    dev = device()
    assert len(hello_acks(dev, stray + HELLO, 0.0)) == 1  # answered in the same call


@pytest.mark.parametrize(
    "mtype, longest",
    [
        (P.MsgType.HELLO, 4),
        (P.MsgType.COMMAND, 131),
        (P.MsgType.STOP, 1),
        (P.MsgType.HEARTBEAT, 0),
        (P.MsgType.STATE, 314),
        (P.MsgType.NACK, 257),
    ],
)
def test_a_length_beyond_the_types_maximum_is_a_framing_error(mtype, longest):
    dec = P.FrameDecoder()
    assert dec.limit(1, mtype) == longest
    assert [f.seq for f in dec.feed(header(mtype, longest + 1) + HELLO)] == [77]
    assert dec.length_errors == 1


def test_the_type_maxima_fit_the_largest_real_messages():
    caps = default_capabilities()
    big = Command(CommandMode.EFFORT, (1.0,) * 32)
    assert len(P.encode_payload(P.CommandMsg(big))) == P.MAX_PAYLOAD_OF[P.MsgType.COMMAND]
    st_ = GloveState(1.0, (0.0,) * 32, (0.0,) * 32, (0.0,) * 5)
    assert len(P.encode_payload(P.StateMsg(st_))) == P.MAX_PAYLOAD_OF[P.MsgType.STATE]
    assert (
        len(P.encode_payload(P.Nack(P.NackCode.BAD_PAYLOAD, "x" * 300)))
        == P.MAX_PAYLOAD_OF[P.MsgType.NACK]
    )
    assert len(P.encode_payload(P.HelloAck(1, 100, caps))) <= P.MAX_PAYLOAD_OF[P.MsgType.HELLO_ACK]


def test_a_header_whose_payload_never_comes_expires_after_the_frame_timeout():
    # HELLO_ACK may be 1024 bytes long, so only the timeout can tell this header is stray.
    dec = P.FrameDecoder()
    assert dec.feed(header(P.MsgType.HELLO_ACK, 1024), now=0.0) == []
    assert dec.feed(HELLO, now=0.01) == []  # inside the stray frame's "payload", for now
    assert dec.poll(0.04) == []
    frames = dec.poll(0.0501 + 0.001)
    assert [f.seq for f in frames] == [77] and dec.timeouts == 1 and dec.buffered == 0


def test_nested_stray_headers_all_expire_at_once_but_fresh_bytes_do_not():
    dec = P.FrameDecoder()
    junk = b"".join(header(P.MsgType.HELLO_ACK, 1000 - 10 * k) for k in range(20))
    dec.feed(junk, now=0.0)
    partial = HELLO[:6]
    dec.feed(partial, now=0.049)  # a real frame just starting to arrive
    assert dec.poll(0.06) == []
    assert dec.timeouts >= 20 and dec.buffered == len(partial)  # only the fresh bytes remain
    assert [f.seq for f in dec.feed(HELLO[6:], now=0.07)] == [77]


def test_a_split_frame_within_the_timeout_is_assembled_and_without_a_time_nothing_expires():
    dec = P.FrameDecoder()
    assert dec.feed(HELLO[:5], now=0.0) == [] and dec.poll(0.04) == []
    assert [f.seq for f in dec.feed(HELLO[5:], now=0.045)] == [77]
    untimed = P.FrameDecoder()
    untimed.feed(header(P.MsgType.HELLO_ACK, 1024))
    assert untimed.feed(HELLO) == [] and untimed.timeouts == 0


@settings(
    max_examples=200, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)
@given(
    st.lists(
        st.one_of(
            st.binary(max_size=80),
            st.builds(
                header,
                st.integers(0, 255),
                st.integers(0, 0xFFFF),
                st.sampled_from([1, 1, 2, 0xFF]),
            ),
            st.builds(
                lambda m: P.encode(m, 5)[:-1],
                st.sampled_from([P.Hello(), P.Stop(1), P.Heartbeat()]),
            ),
            st.builds(lambda b: P.encode(P.Heartbeat(), 3)[:-1] + bytes([b]), st.integers(0, 255)),
        ),
        max_size=10,
    ),
    st.floats(0.0, 0.2),
)
def test_after_any_byte_stream_a_hello_is_answered_within_one_frame_timeout(chunks, gap_s):
    dev = device()
    t = 0.0
    for c in chunks:
        dev.receive(c, t)
        t += 0.001
    t += gap_s
    acks = hello_acks(dev, HELLO, t)
    if not acks:
        acks = hello_acks(dev, b"", t + P.FRAME_TIMEOUT_S + 0.002)
    assert [f.seq for f in acks] == [77]


# -- the emulator's transport -----------------------------------------------------------------


def read_frames(sock: socket.socket, timeout_s: float = 1.0) -> list[P.Frame]:
    dec, frames = P.FrameDecoder(), []
    sock.settimeout(timeout_s)
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        try:
            data = sock.recv(65536)
        except TimeoutError:
            break
        if not data:
            break
        frames += dec.feed(data)
        if frames:
            sock.settimeout(0.05)
    return frames


def serve_in_thread(dev: GloveDevice, conn: socket.socket, seconds: float) -> threading.Thread:
    th = threading.Thread(target=serve_connection, args=(dev, conn, seconds), daemon=True)
    th.start()
    return th


def test_tcp_clients_do_not_inherit_each_others_garbage():
    dev = device()
    host, dev_side = socket.socketpair()
    th = serve_in_thread(dev, dev_side, 5.0)
    host.sendall(
        P.encode(P.Hello(1, 1, 500), 1) + header(P.MsgType.HELLO_ACK, 1024) + b"\x00" * 100
    )
    assert any(f.type == P.MsgType.HELLO_ACK for f in read_frames(host, 0.5))
    host.close()
    th.join(2.0)
    assert not th.is_alive()
    assert dev.decoder.buffered == 0 and not dev.session and dev.counters.disconnects == 1
    assert dev.world.target_effort == [0.0] * 7


def test_a_host_that_stops_reading_cannot_block_the_device_and_its_watchdog_fires():
    dev = device()
    host, dev_side = socket.socketpair()
    for s in (host, dev_side):
        s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    th = serve_in_thread(dev, dev_side, 5.0)
    host.sendall(P.encode(P.Hello(1, 1, 100), 1))
    assert any(f.type == P.MsgType.HELLO_ACK for f in read_frames(host, 1.0))
    host.sendall(
        P.encode(
            P.CommandMsg(
                Command(CommandMode.EFFORT, (0.0, 3.0, 3.0, 3.0, 3.0, 3.0, 0.0), Phase.HOLD)
            ),
            2,
        )
    )
    # From now on the host never reads, but keeps the link busy (so only the stall can trip it).
    host.settimeout(0.5)
    t_end = time.monotonic() + 0.8
    seq = 3
    while time.monotonic() < t_end:
        try:
            host.send(b"".join(P.encode(P.StateRequest(), seq + k) for k in range(20)))
        except TimeoutError:
            break  # the device stopped reading: the old, blocking emulator
        seq += 20
        time.sleep(0.005)
    assert dev.latched & Fault.WATCHDOG, "the device's link watchdog did not fire"
    assert dev.world.target_effort == [0.0] * 7
    assert dev.counters.send_stalls == 1 and dev.counters.replies_dropped > 0
    assert th.is_alive()  # still serving, not stuck in a send
    host.close()
    th.join(2.0)


# -- the real emulator process, pty and TCP ---------------------------------------------------

serial = pytest.importorskip("serial")


def drip(port, data: bytes, every_s: float = 0.01) -> None:
    for b in data:
        port.write(bytes([b]))
        time.sleep(every_s)


def streams() -> list[tuple[str, bytes | None]]:
    rng = random.Random(8)
    bad_crc = bytearray(HELLO)
    bad_crc[-1] ^= 0x5A
    out: list[tuple[str, bytes | None]] = [
        ("the issue's stray COMMAND header", bytes.fromhex("a55a010200000004")),
        ("HELLO_ACK header announcing 1024 bytes", header(P.MsgType.HELLO_ACK, 1024)),
        ("unknown type announcing 1000 bytes", header(0x42, 1000)),
        ("unsupported version announcing 1024 bytes", header(0x01, 1024, version=9)),
        ("oversized length", header(0x01, 60000)),
        ("bad CRCs", bytes(bad_crc) * 20),
        (
            "nested stray headers",
            b"".join(header(P.MsgType.HELLO_ACK, 1000 - 8 * k) for k in range(30)),
        ),
        ("a lone trailing A5", b"\x00\x01\xa5"),
        ("half a HELLO", HELLO[:6]),
        ("slow-drip header", None),
    ]
    for k in range(4):
        out.append((f"random garbage {k}", rng.randbytes(rng.randint(10, 3000))))
    return out


@pytest.mark.parametrize("transport", ["pty", "tcp"])
def test_a_handshake_succeeds_within_one_timeout_after_any_byte_stream(emulator, transport):
    emu = emulator(*(("--tcp", "0") if transport == "tcp" else ()), "--object", "none")
    from visgrasp.control.serial_backend import SerialBackend

    handshake_s = 0.5
    b = SerialBackend(emu.url, retries=0, handshake_timeout_s=handshake_s, link_timeout_ms=500)
    b.configure()
    b.activate()
    worst = 0.0
    try:
        for name, stream in streams():
            b.deactivate()
            if stream is None:
                b._port.write(header(P.MsgType.HELLO_ACK, 1024))
                drip(b._port, bytes(range(20)))  # bytes keep coming, slower than a frame would
            else:
                b._port.write(stream)
            t0 = time.monotonic()
            b.activate()  # HELLO on the same link, one attempt only
            worst = max(worst, time.monotonic() - t0)
            assert b.lifecycle is Lifecycle.ACTIVE, name
        assert worst < handshake_s
        assert b.stats.retries == 0 and b.stats.timeouts == 0
    finally:
        b.shutdown()
    if transport == "tcp":
        # A client that leaves garbage behind does not stall the next one.
        host, port = emu.url.removeprefix("socket://").rsplit(":", 1)
        with socket.create_connection((host, int(port))) as s:
            s.sendall(header(P.MsgType.HELLO_ACK, 1024) + b"\x00" * 10)
        b2 = SerialBackend(emu.url, retries=0, handshake_timeout_s=handshake_s)
        t0 = time.monotonic()
        b2.configure()  # one attempt
        assert b2.lifecycle is Lifecycle.INACTIVE and time.monotonic() - t0 < handshake_s
        b2.shutdown()
