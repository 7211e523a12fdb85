"""Wire protocol: round trip of every message type, CRC, and fuzzing of the frame decoder and of
the device side (malformed, truncated, wrong-CRC, out-of-order frames are rejected and counted)."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from visgrasp.control import protocol as P
from visgrasp.control.emulator import GloveDevice
from visgrasp.control.sim import OBJECTS, GloveWorld, default_capabilities
from visgrasp.control.types import Command, CommandMode, Fault, GloveState, Phase

CAPS = default_capabilities()
STATE = GloveState(
    timestamp_s=1.25,
    efforts=tuple(float(i) for i in range(7)),
    joint_deg=(10.0,) * 7,
    fsr_n=(0.5, 0.25, 0.0, 1.0, 2.0),
    accel_mps2=(0.0, 0.5, 9.75),
    gyro_dps=(1.0, -1.0, 0.0),
    faults=Fault.WATCHDOG | Fault.ESTOP,
    ack_seq=65535,
)
MESSAGES = [
    P.Hello(1, 1, 150),
    P.HelloAck(1, 150, CAPS),
    P.CommandMsg(Command(CommandMode.EFFORT, (200.0, 2.0, 2.0, 2.0, 2.0, 2.0, 0.0), Phase.LIFT)),
    P.CommandMsg(Command(CommandMode.POSITION, (45.0,) * 7, Phase.OPEN)),
    P.CommandMsg(Command(CommandMode.RELEASE, (0.0,) * 7, Phase.RELEASE)),
    P.StateMsg(STATE),
    P.Heartbeat(),
    P.HeartbeatAck(123456789, Fault.STALE_FEEDBACK),
    P.StateRequest(),
    P.Stop(2),
    P.Nack(P.NackCode.OUT_OF_RANGE, "index effort 11 outside [0, 10] N"),
]


def test_crc16_ccitt_false_check_value():
    assert P.crc16(b"123456789") == 0x29B1
    assert P.crc16(b"") == 0xFFFF


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: type(m).__name__)
def test_every_message_type_round_trips(msg):
    frame = P.encode(msg, 4242)
    f = P.decode(frame)
    assert (f.version, f.seq) == (P.PROTOCOL_VERSION, 4242)
    back = P.decode_payload(f.type, f.payload)
    assert back == msg
    assert f.type == P._TYPE_OF[type(msg)]


def test_frame_layout_is_as_documented():
    frame = P.encode(P.Stop(7), 0x0102)
    assert frame[:2] == b"\xa5\x5a"
    assert frame[2] == 1 and frame[3] == P.MsgType.STOP
    assert frame[4:6] == b"\x02\x01"  # seq little endian
    assert frame[6:8] == b"\x01\x00"  # payload length
    assert frame[8] == 7
    assert struct.unpack("<H", frame[9:11])[0] == P.crc16(frame[2:9])


def test_seq_newer_wraps():
    assert P.seq_newer(0, 0xFFFF) and P.seq_newer(0x7FFF, 0) and not P.seq_newer(0x8000, 0)
    assert not P.seq_newer(3, 3)


@pytest.mark.parametrize(
    "mtype, payload, match",
    [
        (P.MsgType.COMMAND, b"\x00\x00\x07" + b"\x00" * 8, "truncated"),
        (P.MsgType.COMMAND, b"\x09\x00\x00", "unknown mode"),
        (P.MsgType.COMMAND, b"\x00\x00\x40", "exceeds 32"),
        (P.MsgType.HELLO, b"\x01\x01\x64\x00\x00", "trailing"),
        (P.MsgType.STOP, b"", "truncated"),
        (P.MsgType.NACK, b"\x63\x00", "unknown code"),
        (0x42, b"", "unknown message type 0x42"),
    ],
)
def test_malformed_payloads_raise_named_protocol_errors(mtype, payload, match):
    with pytest.raises(P.ProtocolError, match=match):
        P.decode_payload(mtype, payload)


def test_decoder_counts_crc_errors_and_resyncs():
    good = P.encode(P.Stop(1), 5)
    bad = bytearray(good)
    bad[-1] ^= 0xFF
    dec = P.FrameDecoder()
    frames = dec.feed(b"\x00garbage" + bytes(bad) + good)
    assert [f.seq for f in frames] == [5]
    assert dec.crc_errors == 1 and dec.bytes_skipped > 0


def test_decoder_rejects_oversized_length():
    dec = P.FrameDecoder()
    hdr = struct.pack("<2sBBHH", P.SOF, 1, 2, 1, 60000)
    assert dec.feed(hdr + b"\x00" * 20 + P.encode(P.Heartbeat(), 9))[0].seq == 9
    assert dec.length_errors == 1


def test_decoder_reassembles_byte_by_byte():
    frames = b"".join(P.encode(m, i) for i, m in enumerate(MESSAGES))
    dec = P.FrameDecoder()
    got = []
    for b in frames:
        got += dec.feed(bytes([b]))
    assert [f.seq for f in got] == list(range(len(MESSAGES)))
    assert dec.errors() == {"crc": 0, "length": 0, "version": 0, "timeout": 0, "skipped_bytes": 0}


# -- fuzzing ----------------------------------------------------------------------------------

FUZZ = settings(
    max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow]
)


@FUZZ
@given(st.binary(max_size=600), st.integers(1, 64))
def test_random_bytes_never_crash_the_decoder(data, chunk):
    dec = P.FrameDecoder()
    for i in range(0, len(data), chunk):
        for f in dec.feed(data[i : i + chunk]):
            # Anything that comes out passed its CRC; decoding it may fail, but only by ProtocolError.
            try:
                P.decode_payload(f.type, f.payload)
            except P.ProtocolError:
                pass


@FUZZ
@given(
    st.lists(st.tuples(st.sampled_from(MESSAGES), st.integers(0, 0xFFFF)), min_size=1, max_size=6),
    st.lists(st.binary(max_size=40), min_size=7, max_size=7),
)
def test_valid_frames_survive_interleaved_garbage(msgs, junk):
    stream = b""
    for k, (m, seq) in enumerate(msgs):
        stream += junk[k].replace(b"\xa5", b"") + P.encode(m, seq)
    dec = P.FrameDecoder()
    frames = dec.feed(stream)
    assert [(f.seq, P.decode_payload(f.type, f.payload)) for f in frames] == [
        (s, m) for m, s in msgs
    ]


@FUZZ
@given(st.sampled_from(MESSAGES), st.data())
def test_any_single_bit_flip_is_rejected(msg, data):
    frame = bytearray(P.encode(msg, 77))
    bit = data.draw(st.integers(0, len(frame) * 8 - 1))
    frame[bit // 8] ^= 1 << (bit % 8)
    dec = P.FrameDecoder()
    frames = dec.feed(bytes(frame))
    # CRC-16 detects every single-bit error, so nothing valid can come out of a flipped frame,
    # except a flip inside the SOF/length that merely makes the frame incomplete.
    assert not frames
    assert (
        dec.crc_errors + dec.length_errors + int(dec.buffered > 0) + int(dec.bytes_skipped > 0) >= 1
    )


@FUZZ
@given(st.sampled_from(MESSAGES), st.data())
def test_truncated_frames_yield_nothing(msg, data):
    frame = P.encode(msg, 3)
    cut = data.draw(st.integers(0, len(frame) - 1))
    dec = P.FrameDecoder()
    assert dec.feed(frame[:cut]) == []
    # ...and the rest completes it.
    assert len(dec.feed(frame[cut:])) == 1


# -- the device side --------------------------------------------------------------------------


def device() -> GloveDevice:
    caps = default_capabilities()
    return GloveDevice(GloveWorld(OBJECTS["wine glass"], caps, seed=0), caps)


def replies(dev: GloveDevice, data: bytes, now: float = 0.0) -> list:
    out = []
    for f in P.FrameDecoder().feed(dev.receive(data, now)):
        out.append((f.seq, P.decode_payload(f.type, f.payload)))
    return out


def hello(dev, seq=1, now=0.0):
    ((s, ack),) = replies(dev, P.encode(P.Hello(1, 1, 100), seq), now)
    assert isinstance(ack, P.HelloAck) and s == seq
    return ack


def cmd(value, n=7, mode=CommandMode.EFFORT):
    return P.CommandMsg(Command(mode, (value,) * n, Phase.CLOSE))


def test_device_handshake_command_and_state():
    dev = device()
    ((_, nack),) = replies(dev, P.encode(cmd(1.0), 1))
    assert isinstance(nack, P.Nack) and nack.code is P.NackCode.NOT_READY
    ack = hello(dev, 2)
    assert ack.capabilities == CAPS
    ((s, st_),) = replies(dev, P.encode(cmd(1.0), 3), 0.002)
    assert s == 3 and isinstance(st_, P.StateMsg) and st_.state.ack_seq == 3
    assert dev.world.target_effort == [1.0] * 7


def test_device_rejects_and_counts_out_of_order_and_answers_duplicates():
    dev = device()
    hello(dev)
    replies(dev, P.encode(cmd(1.0), 10), 0.001)
    ((_, dup),) = replies(dev, P.encode(cmd(1.0), 10), 0.002)
    assert isinstance(dup, P.StateMsg) and dev.counters.duplicates == 1
    ((_, old),) = replies(dev, P.encode(cmd(2.0), 9), 0.003)
    assert isinstance(old, P.Nack) and old.code is P.NackCode.OUT_OF_ORDER
    assert dev.counters.out_of_order == 1
    assert dev.world.target_effort == [1.0] * 7  # the stale command was not applied


@pytest.mark.parametrize("value", [math.nan, math.inf, -1.0, CAPS.actuators[2].max_effort + 0.5])
def test_device_refuses_out_of_range_commands_and_goes_safe(value):
    dev = device()
    hello(dev)
    replies(dev, P.encode(cmd(1.0), 2), 0.001)
    bad = P.CommandMsg(
        Command(CommandMode.EFFORT, (0.0, 0.0, value, 0.0, 0.0, 0.0, 0.0), Phase.HOLD)
    )
    ((_, nack),) = replies(dev, P.encode(bad, 3), 0.002)
    assert isinstance(nack, P.Nack) and nack.code is P.NackCode.OUT_OF_RANGE
    assert dev.world.target_effort == [0.0] * 7  # released, and the bad value never applied
    ((_, again),) = replies(dev, P.encode(cmd(1.0), 4), 0.003)
    assert again.code is P.NackCode.LATCHED_STOP  # latched until the next HELLO
    hello(dev, 5, 0.004)
    ((_, ok),) = replies(dev, P.encode(cmd(1.0), 6), 0.005)
    assert isinstance(ok, P.StateMsg)


def test_device_link_watchdog_releases_and_latches():
    dev = device()
    hello(dev, now=0.0)
    replies(dev, P.encode(cmd(2.0), 2), 0.001)
    dev.tick(0.05)
    assert dev.world.target_effort == [2.0] * 7
    dev.tick(0.2)  # 199 ms without a frame, link timeout 100 ms
    assert dev.world.target_effort == [0.0] * 7
    ((_, hb),) = replies(dev, P.encode(P.Heartbeat(), 3), 0.21)
    assert hb.faults & Fault.WATCHDOG and dev.counters.watchdog_trips == 1


def test_device_nacks_wrong_version_unknown_type_and_host_messages():
    dev = device()
    ((_, a),) = replies(dev, P.encode_frame(P.MsgType.HEARTBEAT, 1, b"", version=9))
    ((_, b),) = replies(dev, P.encode_frame(0x42, 2, b""))
    ((_, c),) = replies(dev, P.encode(P.StateMsg(STATE), 3))
    ((_, d),) = replies(dev, P.encode_frame(P.MsgType.COMMAND, 4, b"\x00"))
    assert [a.code, b.code, c.code, d.code] == [
        P.NackCode.UNSUPPORTED_VERSION,
        P.NackCode.UNKNOWN_TYPE,
        P.NackCode.UNKNOWN_TYPE,
        P.NackCode.BAD_PAYLOAD,
    ]
    assert (
        dev.counters.version_errors == 1
        and dev.counters.unknown_type == 2
        and dev.counters.bad_payload == 1
    )
    ((_, v),) = replies(dev, P.encode(P.Hello(5, 7, 100), 5))
    assert v.code is P.NackCode.UNSUPPORTED_VERSION


@FUZZ
@given(
    st.lists(
        st.one_of(
            st.binary(max_size=64),
            st.builds(
                lambda t, s, p: P.encode_frame(t, s, p),
                st.integers(0, 255),
                st.integers(0, 0xFFFF),
                st.binary(max_size=64),
            ),
            st.builds(
                lambda m, s: P.encode(m, s), st.sampled_from(MESSAGES), st.integers(0, 0xFFFF)
            ),
        ),
        max_size=12,
    )
)
def test_device_survives_any_byte_stream_and_never_applies_bad_values(chunks):
    dev = device()
    t = 0.0
    for c in chunks:
        t += 0.001
        out = dev.receive(c, t)
        for f in P.FrameDecoder().feed(out):
            P.decode_payload(f.type, f.payload)  # every reply is itself a valid message
        for spec, v in zip(dev.caps.actuators, dev.world.target_effort):
            assert math.isfinite(v) and 0.0 <= v <= spec.max_effort


def test_documented_example_frames():
    doc = (Path(__file__).resolve().parents[2] / "docs" / "protocol.md").read_text()
    examples = {
        "a5 5a 01 01 01 00 04 00 01 01 64 00 47 a2": P.encode(P.Hello(1, 1, 100), 1),
        "a5 5a 01 05 03 00 01 00 01 6d c3": P.encode(P.Stop(1), 3),
        "a5 5a 01 03 04 00 00 00 93 6f": P.encode(P.Heartbeat(), 4),
        (
            "a5 5a 01 02 02 00 1f 00 00 02 07 00 00 48 43 00 00 00 40 00 00 00 40 00 00 00 40 00 00 00 40 "
            "00 00 00 40 00 00 00 00 24 b7"
        ): P.encode(
            P.CommandMsg(
                Command(CommandMode.EFFORT, (200.0, 2.0, 2.0, 2.0, 2.0, 2.0, 0.0), Phase.CLOSE)
            ),
            2,
        ),
    }
    for text, frame in examples.items():
        assert text in doc
        assert frame.hex(" ") == text


@FUZZ
@given(st.sampled_from(MESSAGES), st.binary(max_size=20), st.data())
def test_needed_hint_completes_frames_exactly(msg, junk, data):
    stream = junk.replace(b"\xa5", b"") + P.encode(msg, 1)
    dec = P.FrameDecoder()
    pos, got = 0, []
    while pos < len(stream):
        n = dec.needed()
        assert n >= 1
        got += dec.feed(stream[pos : pos + n])
        pos += n
    assert len(got) == 1 and dec.buffered == 0
