"""The glove wire protocol (docs/protocol.md): framing, CRC-16, message encoding and decoding.

Pure bytes in, bytes out; no I/O here, so the host (SerialBackend) and the firmware side (the
emulator) share one implementation and the fuzz tests can hit it directly.
"""

from __future__ import annotations

import binascii
import math
import struct
from collections import deque
from dataclasses import dataclass, field
from enum import IntEnum

from ..errors import HardwareError
from ..records import FINGERS
from .types import (
    ActuatorKind,
    ActuatorSpec,
    Capabilities,
    Command,
    CommandMode,
    Fault,
    GloveState,
    Phase,
)

PROTOCOL_VERSION = 1
SUPPORTED_VERSIONS = (1,)
SOF = b"\xa5\x5a"
HEADER = struct.Struct("<2sBBHH")  # sof, version, type, seq, payload length
HEADER_SIZE = HEADER.size  # 8
CRC_SIZE = 2
MAX_PAYLOAD = 1024
# A frame not complete this long after its first byte arrived is abandoned (resync one byte
# after its start of frame). 50 ms is five times the longest frame at 1 Mbaud.
FRAME_TIMEOUT_S = 0.05


class MsgType(IntEnum):
    HELLO = 0x01
    COMMAND = 0x02
    HEARTBEAT = 0x03
    STATE_REQUEST = 0x04
    STOP = 0x05
    HELLO_ACK = 0x81
    STATE = 0x82
    HEARTBEAT_ACK = 0x83
    NACK = 0xFF


# The longest valid payload of each version-1 message type (32 actuators, 5 FSRs, 255-byte strings).
# A header announcing more cannot start a valid frame, so the receiver resynchronises at once
# instead of swallowing the following frames as its "payload". Unknown types: MAX_PAYLOAD.
MAX_PAYLOAD_OF: dict[int, int] = {  # keyed by int: a frame's type byte may be any value
    MsgType.HELLO: 4,
    MsgType.COMMAND: 3 + 4 * 32,
    MsgType.HEARTBEAT: 0,
    MsgType.STATE_REQUEST: 0,
    MsgType.STOP: 1,
    MsgType.HELLO_ACK: MAX_PAYLOAD,
    MsgType.STATE: 13 + 2 * 4 * 32 + 1 + 4 * 5 + 24,
    MsgType.HEARTBEAT_ACK: 10,
    MsgType.NACK: 2 + 255,
}


class NackCode(IntEnum):
    UNSUPPORTED_VERSION = 1
    UNKNOWN_TYPE = 2
    BAD_PAYLOAD = 3
    OUT_OF_RANGE = 4
    OUT_OF_ORDER = 5
    NOT_READY = 6
    LATCHED_STOP = 7


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor).

    >>> hex(crc16(b"123456789"))
    '0x29b1'
    """
    return binascii.crc_hqx(data, 0xFFFF)


class ProtocolError(HardwareError):
    """A frame or message does not follow docs/protocol.md."""


# -- messages -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Hello:
    min_version: int = PROTOCOL_VERSION
    max_version: int = PROTOCOL_VERSION
    link_timeout_ms: int = 100


@dataclass(frozen=True)
class HelloAck:
    version: int
    link_timeout_ms: int
    capabilities: Capabilities


@dataclass(frozen=True)
class CommandMsg:
    command: Command


@dataclass(frozen=True)
class StateMsg:
    state: GloveState


@dataclass(frozen=True)
class Heartbeat:
    pass


@dataclass(frozen=True)
class HeartbeatAck:
    device_time_us: int
    faults: Fault


@dataclass(frozen=True)
class StateRequest:
    pass


@dataclass(frozen=True)
class Stop:
    reason: int = 0


@dataclass(frozen=True)
class Nack:
    code: NackCode
    message: str = ""


Message = (
    Hello | HelloAck | CommandMsg | StateMsg | Heartbeat | HeartbeatAck | StateRequest | Stop | Nack
)

_TYPE_OF = {
    Hello: MsgType.HELLO,
    HelloAck: MsgType.HELLO_ACK,
    CommandMsg: MsgType.COMMAND,
    StateMsg: MsgType.STATE,
    Heartbeat: MsgType.HEARTBEAT,
    HeartbeatAck: MsgType.HEARTBEAT_ACK,
    StateRequest: MsgType.STATE_REQUEST,
    Stop: MsgType.STOP,
    Nack: MsgType.NACK,
}


def _str(s: str) -> bytes:
    b = s.encode("ascii", "replace")[:255]
    return bytes([len(b)]) + b


class _Reader:
    def __init__(self, data: bytes) -> None:
        self.data, self.pos = data, 0

    def take(self, fmt: str):
        s = struct.calcsize(fmt)
        if self.pos + s > len(self.data):
            raise ProtocolError(
                f"payload truncated: need {s} more bytes at offset {self.pos}, have {len(self.data) - self.pos}"
            )
        vals = struct.unpack_from(fmt, self.data, self.pos)
        self.pos += s
        return vals if len(vals) > 1 else vals[0]

    def string(self) -> str:
        n = self.take("<B")
        if self.pos + n > len(self.data):
            raise ProtocolError("payload truncated inside a string")
        s = self.data[self.pos : self.pos + n].decode("ascii", "replace")
        self.pos += n
        return s

    def done(self) -> None:
        if self.pos != len(self.data):
            raise ProtocolError(
                f"payload has {len(self.data) - self.pos} unexpected trailing bytes"
            )


def _count(r: _Reader, what: str, limit: int = 32) -> int:
    n = r.take("<B")
    if n > limit:
        raise ProtocolError(f"{what} count {n} exceeds {limit}")
    return n


def encode_payload(msg: Message) -> bytes:
    if isinstance(msg, Hello):
        return struct.pack("<BBH", msg.min_version, msg.max_version, msg.link_timeout_ms)
    if isinstance(msg, HelloAck):
        c = msg.capabilities
        out = bytearray(
            struct.pack(
                "<BHIBB",
                msg.version,
                msg.link_timeout_ms,
                int(round(c.control_period_s * 1e6)),
                c.n_actuators,
                len(c.fsr_fingers),
            )
        )
        out += _str(c.device) + _str(c.firmware)
        for a in c.actuators:
            finger = FINGERS.index(a.finger) if a.finger is not None else 0xFF
            out += struct.pack(
                "<BBffff", int(a.kind), finger, a.max_effort, a.max_rate, a.min_deg, a.max_deg
            )
            out += _str(a.name)
        out += bytes(FINGERS.index(f) for f in c.fsr_fingers)
        return bytes(out)
    if isinstance(msg, CommandMsg):
        cmd = msg.command
        return struct.pack(
            f"<BBB{len(cmd.targets)}f",
            int(cmd.mode),
            int(cmd.phase),
            len(cmd.targets),
            *cmd.targets,
        )
    if isinstance(msg, StateMsg):
        s = msg.state
        n, nf = len(s.efforts), len(s.fsr_n)
        t_us = max(0, int(s.timestamp_s * 1e6)) if math.isfinite(s.timestamp_s) else 0
        return struct.pack(
            f"<QHHB{n}f{n}fB{nf}f3f3f",
            t_us,
            s.ack_seq & 0xFFFF,
            int(s.faults) & 0xFFFF,
            n,
            *s.efforts,
            *s.joint_deg,
            nf,
            *s.fsr_n,
            *s.accel_mps2,
            *s.gyro_dps,
        )
    if isinstance(msg, (Heartbeat, StateRequest)):
        return b""
    if isinstance(msg, HeartbeatAck):
        return struct.pack("<QH", msg.device_time_us, int(msg.faults) & 0xFFFF)
    if isinstance(msg, Stop):
        return struct.pack("<B", msg.reason)
    if isinstance(msg, Nack):
        return struct.pack("<B", int(msg.code)) + _str(msg.message)
    raise ProtocolError(f"cannot encode {type(msg).__name__}")


def decode_payload(mtype: int, payload: bytes) -> Message:
    """Decode a payload of message type `mtype`; raises ProtocolError naming what is wrong."""
    r = _Reader(payload)
    try:
        t = MsgType(mtype)
    except ValueError:
        raise ProtocolError(f"unknown message type 0x{mtype:02x}") from None
    try:
        if t is MsgType.HELLO:
            lo, hi, timeout = r.take("<BBH")
            msg: Message = Hello(lo, hi, timeout)
        elif t is MsgType.HELLO_ACK:
            version, timeout, period_us, n, nf = r.take("<BHIBB")
            if n > 32 or nf > len(FINGERS):
                raise ProtocolError(f"HELLO_ACK announces {n} actuators / {nf} FSRs")
            device, firmware = r.string(), r.string()
            acts = []
            for _ in range(n):
                kind, finger, mx, rate, lo_deg, hi_deg = r.take("<BBffff")
                name = r.string()
                if kind not in (0, 1):
                    raise ProtocolError(f"actuator '{name}' has unknown kind {kind}")
                if finger != 0xFF and finger >= len(FINGERS):
                    raise ProtocolError(f"actuator '{name}' has unknown finger index {finger}")
                acts.append(
                    ActuatorSpec(
                        name,
                        ActuatorKind(kind),
                        None if finger == 0xFF else FINGERS[finger],
                        mx,
                        rate,
                        lo_deg,
                        hi_deg,
                    )
                )
            fsr = []
            for _ in range(nf):
                idx = r.take("<B")
                if idx >= len(FINGERS):
                    raise ProtocolError(f"FSR finger index {idx} unknown")
                fsr.append(FINGERS[idx])
            caps = Capabilities(tuple(acts), tuple(fsr), period_us / 1e6, device, firmware, version)
            msg = HelloAck(version, timeout, caps)
        elif t is MsgType.COMMAND:
            mode, phase, n = r.take("<BBB")
            if n > 32:
                raise ProtocolError(f"COMMAND with {n} targets exceeds 32")
            targets = r.take(f"<{n}f") if n else ()
            targets = (targets,) if n == 1 else tuple(targets)
            if mode not in CommandMode._value2member_map_ or phase not in Phase._value2member_map_:
                raise ProtocolError(f"COMMAND with unknown mode {mode} or phase {phase}")
            msg = CommandMsg(Command(CommandMode(mode), targets, Phase(phase)))
        elif t is MsgType.STATE:
            t_us, ack, faults, n = r.take("<QHHB")
            if n > 32:
                raise ProtocolError(f"STATE with {n} actuators exceeds 32")
            eff = _tuple(r.take(f"<{n}f")) if n else ()
            joints = _tuple(r.take(f"<{n}f")) if n else ()
            nf = _count(r, "FSR", len(FINGERS))
            fsr_n = _tuple(r.take(f"<{nf}f")) if nf else ()
            accel = r.take("<3f")
            gyro = r.take("<3f")
            state = GloveState(
                t_us / 1e6, eff, joints, fsr_n, tuple(accel), tuple(gyro), Fault(faults), ack
            )
            msg = StateMsg(state)
        elif t in (MsgType.HEARTBEAT, MsgType.STATE_REQUEST):
            msg = Heartbeat() if t is MsgType.HEARTBEAT else StateRequest()
        elif t is MsgType.HEARTBEAT_ACK:
            t_us, faults = r.take("<QH")
            msg = HeartbeatAck(t_us, Fault(faults))
        elif t is MsgType.STOP:
            msg = Stop(r.take("<B"))
        else:  # NACK
            code = r.take("<B")
            text = r.string()
            try:
                msg = Nack(NackCode(code), text)
            except ValueError:
                raise ProtocolError(f"NACK with unknown code {code}") from None
        r.done()
    except (HardwareError, struct.error, ValueError) as exc:
        if isinstance(exc, ProtocolError):
            raise
        raise ProtocolError(f"bad {t.name} payload: {exc}") from None
    return msg


def _tuple(v) -> tuple:
    return v if isinstance(v, tuple) else (v,)


# -- frames ---------------------------------------------------------------------------------


def encode_frame(msg_type: int, seq: int, payload: bytes, version: int = PROTOCOL_VERSION) -> bytes:
    if len(payload) > MAX_PAYLOAD:
        raise ProtocolError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    body = HEADER.pack(SOF, version, msg_type, seq & 0xFFFF, len(payload))[2:] + payload
    return SOF + body + struct.pack("<H", crc16(body))


def encode(msg: Message, seq: int) -> bytes:
    """One complete frame for `msg` with sequence number `seq`.

    >>> decode(encode(Stop(3), 7)).seq
    7
    """
    return encode_frame(_TYPE_OF[type(msg)], seq, encode_payload(msg))


@dataclass(frozen=True)
class Frame:
    version: int
    type: int
    seq: int
    payload: bytes


def decode(frame_bytes: bytes) -> Frame:
    """Decode exactly one frame (for tests and tools); raises ProtocolError."""
    dec = FrameDecoder()
    frames = dec.feed(frame_bytes)
    if len(frames) != 1 or dec.buffered:
        raise ProtocolError(
            f"expected one frame, got {len(frames)} (+{dec.buffered} bytes), errors {dec.errors()}"
        )
    return frames[0]


@dataclass
class FrameDecoder:
    """Incremental frame parser: feed it bytes, get complete valid frames back.

    Garbage before a start-of-frame, lengths beyond the message type's maximum, wrong versions and
    CRC errors are skipped and counted (a bad frame is resynchronised one byte after its SOF),
    never raised. Given the time (`feed(data, now)`, `poll(now)`), a frame still incomplete
    `frame_timeout_s` after its first byte arrived is abandoned the same way, so a stray header
    cannot hold back the frames that follow it. Without a time, nothing expires.
    """

    max_payload: int = MAX_PAYLOAD
    frame_timeout_s: float = FRAME_TIMEOUT_S
    frames_ok: int = 0
    crc_errors: int = 0
    length_errors: int = 0
    version_errors: int = 0
    timeouts: int = 0
    bytes_skipped: int = 0
    _buf: bytearray = field(default_factory=bytearray)
    _base: int = 0  # stream offset of _buf[0]
    _arrivals: deque = field(
        default_factory=deque
    )  # (stream offset of a chunk, its arrival time or None)

    @property
    def buffered(self) -> int:
        return len(self._buf)

    def errors(self) -> dict[str, int]:
        return {
            "crc": self.crc_errors,
            "length": self.length_errors,
            "version": self.version_errors,
            "timeout": self.timeouts,
            "skipped_bytes": self.bytes_skipped,
        }

    def reset(self) -> None:
        self._buf.clear()
        self._arrivals.clear()
        self._base = 0

    def limit(self, version: int, mtype: int) -> int:
        """The longest payload a frame of this version and type may announce."""
        if version not in SUPPORTED_VERSIONS:
            return self.max_payload
        return min(self.max_payload, MAX_PAYLOAD_OF.get(mtype, self.max_payload))

    def needed(self) -> int:
        """How many more bytes complete the frame being received (a read-size hint, >= 1)."""
        buf = self._buf
        start = buf.find(SOF)
        if start < 0:
            return HEADER_SIZE - (1 if buf[-1:] == SOF[:1] else 0)
        avail = len(buf) - start
        if avail < HEADER_SIZE:
            return HEADER_SIZE - avail
        _, version, mtype, _, length = HEADER.unpack_from(buf, start)
        if length > self.limit(version, mtype):
            return 1
        return max(1, HEADER_SIZE + length + CRC_SIZE - avail)

    def poll(self, now: float) -> list[Frame]:
        """Expire an incomplete frame that is too old; returns the frames found behind it."""
        return self.feed(b"", now)

    def _drop(self, n: int) -> None:
        del self._buf[:n]
        self._base += n
        arr = self._arrivals
        if not self._buf:
            arr.clear()
            return
        while len(arr) > 1 and arr[1][0] <= self._base:
            arr.popleft()

    def _stale(self, now: float | None) -> bool:
        """True when the first buffered byte arrived more than frame_timeout_s before `now`."""
        if now is None or not self._arrivals:
            return False
        t0 = self._arrivals[0][1]
        return t0 is not None and now - t0 > self.frame_timeout_s

    def feed(self, data: bytes, now: float | None = None) -> list[Frame]:
        if data:
            self._arrivals.append((self._base + len(self._buf), now))
            self._buf += data
        buf = self._buf
        out: list[Frame] = []
        while True:
            start = buf.find(SOF)
            if start < 0:
                # Keep a trailing 0xA5 (it may be the first half of the next SOF) unless it is stale.
                keep = 1 if buf[-1:] == SOF[:1] else 0
                self.bytes_skipped += len(buf) - keep
                self._drop(len(buf) - keep)
                if keep and self._stale(now):
                    self.bytes_skipped += 1
                    self._drop(1)
                return out
            if start:
                self.bytes_skipped += start
                self._drop(start)
            if len(buf) < HEADER_SIZE:
                if self._stale(now):
                    self.timeouts += 1
                    self.bytes_skipped += 1
                    self._drop(1)
                    continue
                return out
            _, version, mtype, seq, length = HEADER.unpack_from(buf, 0)
            if length > self.limit(version, mtype):
                self.length_errors += 1
                self.bytes_skipped += 1
                self._drop(1)
                continue
            total = HEADER_SIZE + length + CRC_SIZE
            if len(buf) < total:
                if self._stale(now):
                    self.timeouts += 1
                    self.bytes_skipped += 1
                    self._drop(1)
                    continue
                return out
            body = bytes(buf[2 : HEADER_SIZE + length])
            (crc,) = struct.unpack_from("<H", buf, HEADER_SIZE + length)
            if crc != crc16(body):
                self.crc_errors += 1
                self.bytes_skipped += 1
                self._drop(1)
                continue
            self._drop(total)
            if version not in SUPPORTED_VERSIONS:
                self.version_errors += 1
                out.append(Frame(version, mtype, seq, body[HEADER_SIZE - 2 :]))  # caller NACKs it
                continue
            self.frames_ok += 1
            out.append(Frame(version, mtype, seq, body[HEADER_SIZE - 2 :]))


def seq_newer(a: int, b: int) -> bool:
    """True when 16-bit sequence number `a` comes after `b` (serial-number arithmetic).

    >>> seq_newer(1, 0xFFFF), seq_newer(5, 9)
    (True, False)
    """
    d = (a - b) & 0xFFFF
    return 0 < d < 0x8000
