"""SerialBackend: a real glove (or the emulator) over pyserial, speaking docs/protocol.md.

Any pyserial URL works (`/dev/ttyACM0`, a pty path, `socket://127.0.0.1:PORT`, `loop://`);
timeouts with bounded retries, version handshake, STOP on every failure, reconnect with backoff.
"""

from __future__ import annotations

import logging
import time
from dataclasses import asdict, dataclass
from typing import Protocol, TypeVar

from ..errors import HardwareError, require
from . import protocol as P
from .backend import HardwareBackend
from .types import Capabilities, Command, GloveState, Lifecycle

log = logging.getLogger(__name__)

_Reply = TypeVar("_Reply", bound=P.Message)


class _Port(Protocol):
    """What this backend uses of a pyserial port (pyserial ships no type stubs)."""

    @property
    def in_waiting(self) -> int: ...
    def read(self, size: int = 1) -> bytes: ...
    def write(self, data: bytes) -> int | None: ...
    def reset_input_buffer(self) -> None: ...
    def close(self) -> None: ...


@dataclass
class LinkStats:
    frames_sent: int = 0
    frames_received: int = 0
    retries: int = 0
    timeouts: int = 0
    out_of_order: int = 0
    unexpected: int = 0
    nacks: int = 0
    reconnects: int = 0
    exchanges: int = 0  # command -> state pairs
    round_trips: int = (
        0  # request/reply pairs timed inside one call (handshake, retries, heartbeats)
    )
    round_trip_s_total: float = 0.0
    round_trip_s_max: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)


class SerialBackend(HardwareBackend):
    """The glove over a serial link.

    ``timeout_s`` bounds the wait for each reply; a missing reply is re-sent (the device answers a
    repeated sequence number without re-applying it) at most ``retries`` times, then the backend
    sends STOP and enters ERROR. ``link_timeout_ms`` is the device's watchdog, asked for in the
    handshake: the device releases every actuator when no valid frame arrives for that long.
    """

    def __init__(
        self,
        url: str,
        *,
        baudrate: int = 1_000_000,
        timeout_s: float = 0.02,
        retries: int = 3,
        handshake_timeout_s: float = 0.5,
        link_timeout_ms: int = 100,
        reconnect_attempts: int = 5,
        reconnect_backoff_s: float = 0.1,
    ) -> None:
        super().__init__()
        if not url:
            raise HardwareError(
                "serial URL is empty; give a device path, socket://127.0.0.1:PORT or loop://"
            )
        if not (timeout_s > 0 and retries >= 0 and handshake_timeout_s > 0):
            raise HardwareError("timeout_s and handshake_timeout_s must be > 0 and retries >= 0")
        if not baudrate > 0:
            raise HardwareError(f"baudrate must be > 0, got {baudrate!r}")
        self.url = url
        self.baudrate = baudrate
        self.timeout_s = timeout_s
        self.retries = retries
        self.handshake_timeout_s = handshake_timeout_s
        self.link_timeout_ms = link_timeout_ms
        self.reconnect_attempts = reconnect_attempts
        self.reconnect_backoff_s = reconnect_backoff_s
        self.stats = LinkStats()
        # A half-received frame is abandoned after the frame timeout, or after twice the time the
        # longest frame takes at this baud rate when that is longer (slow UARTs).
        longest_s = (
            (P.HEADER_SIZE + P.MAX_PAYLOAD + P.CRC_SIZE) * 10 / baudrate if baudrate > 0 else 0.0
        )
        self.decoder = P.FrameDecoder(frame_timeout_s=max(P.FRAME_TIMEOUT_S, 2 * longest_s))
        self._port: _Port | None = None
        self._tx_seq = 0
        self._pending: tuple[int, bytes] | None = (
            None  # (seq, frame) of the command awaiting its STATE
        )
        self.device_link_timeout_ms: int | None = None
        self.last_round_trip_s: float | None = None
        self._t_sent = 0.0

    # -- link -----------------------------------------------------------------------------
    def _open(self) -> None:
        serial = require("serial", "serial", "the serial glove backend")
        try:
            # A short fixed read timeout: reads return as soon as bytes arrive, and changing the
            # timeout per call would cost a tcsetattr each time.
            port: _Port = serial.serial_for_url(
                self.url,
                baudrate=self.baudrate,
                timeout=min(0.005, self.timeout_s),
                write_timeout=max(0.1, self.timeout_s * 5),
            )
            self._port = port
        except (serial.SerialException, ValueError, OSError) as exc:
            raise HardwareError(f"cannot open serial port '{self.url}': {exc}") from None
        self.decoder.reset()
        sock = getattr(
            self._port, "_socket", None
        )  # socket:// : small frames must not wait for Nagle
        if sock is not None:
            import socket

            try:
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            except OSError as exc:
                log.warning("could not set TCP_NODELAY on %s: %s", self.url, exc)
        try:
            port.reset_input_buffer()
        except Exception:  # noqa: BLE001 - not every URL handler supports it
            pass

    def _close(self) -> None:
        port, self._port = self._port, None
        if port is not None:
            try:
                port.close()
            except Exception as exc:  # noqa: BLE001
                log.warning("closing %s failed: %s", self.url, exc)

    def _next_seq(self) -> int:
        self._tx_seq = (self._tx_seq + 1) & 0xFFFF
        return self._tx_seq

    def _send(self, data: bytes) -> None:
        if self._port is None:
            raise HardwareError(f"serial port '{self.url}' is not open")
        with self._tx_lock:
            self._port.write(data)
        self.stats.frames_sent += 1

    def _receive(self, seq: int, deadline: float) -> P.Message | None:
        """The decoded reply carrying `seq`, or None at the deadline; other frames are counted and dropped."""
        port = self._port
        if port is None:
            raise HardwareError(f"serial port '{self.url}' is not open")
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return None
            # Ask for exactly what completes the frame (or all that is waiting): pyserial's read
            # returns once it has that many bytes, instead of one select+recv per byte on sockets.
            chunk = port.read(max(port.in_waiting, self.decoder.needed()))
            # Fed with the time even when empty, so a stray header from the device expires.
            for frame in self.decoder.feed(chunk, time.monotonic()):
                if frame.version not in P.SUPPORTED_VERSIONS:
                    continue  # counted by the decoder
                self.stats.frames_received += 1
                if frame.seq != seq:
                    self.stats.out_of_order += 1
                    continue
                try:
                    msg = P.decode_payload(frame.type, frame.payload)
                except P.ProtocolError as exc:
                    self.stats.unexpected += 1
                    log.warning("dropped a malformed reply: %s", exc)
                    continue
                return msg

    def _transact(
        self, frame: bytes, seq: int, expect: tuple[type[_Reply], ...], timeout_s: float, what: str
    ) -> _Reply:
        """Send `frame` and wait for a reply of one of the `expect` types, re-sending on timeouts."""
        last = "no reply"
        for attempt in range(self.retries + 1):
            if attempt:
                self.stats.retries += 1
            t0 = time.monotonic()
            self._send(frame)
            msg = self._receive(seq, t0 + timeout_s)
            if msg is None:
                self.stats.timeouts += 1
                last = f"no reply within {timeout_s * 1000:.0f} ms"
                continue
            if isinstance(msg, P.Nack):
                self.stats.nacks += 1
                raise HardwareError(f"device refused {what}: {msg.code.name}: {msg.message}")
            if not isinstance(msg, expect):
                self.stats.unexpected += 1
                last = f"unexpected {type(msg).__name__} in reply to {what}"
                continue
            self._count_round_trip(time.monotonic() - t0)
            return msg
        raise HardwareError(
            f"{what} failed after {self.retries + 1} attempt(s) on '{self.url}': {last}"
        )

    def _count_round_trip(self, rt: float) -> None:
        st = self.stats
        st.round_trips += 1
        st.round_trip_s_total += rt
        st.round_trip_s_max = max(st.round_trip_s_max, rt)
        self.last_round_trip_s = rt

    def _handshake(self) -> Capabilities:
        seq = self._next_seq()
        frame = P.encode(
            P.Hello(min(P.SUPPORTED_VERSIONS), max(P.SUPPORTED_VERSIONS), self.link_timeout_ms), seq
        )
        ack = self._transact(
            frame, seq, (P.HelloAck,), self.handshake_timeout_s, "handshake (HELLO)"
        )
        if ack.version not in P.SUPPORTED_VERSIONS:
            raise HardwareError(
                f"device chose protocol version {ack.version}; this host speaks {P.SUPPORTED_VERSIONS}"
            )
        self.device_link_timeout_ms = ack.link_timeout_ms
        self._pending = None
        return ack.capabilities

    # -- hooks ----------------------------------------------------------------------------
    def _on_configure(self) -> Capabilities:
        self._open()
        return self._handshake()

    def _on_activate(self) -> None:
        # A fresh HELLO clears any latched STOP/WATCHDOG on the device (e.g. after deactivate).
        caps = self._handshake()
        if (
            caps != self.capabilities
        ):  # another glove, or new limits: the controller's caps are stale
            raise HardwareError(
                "device capabilities changed between configure and activate; reconfigure "
                "(recover() then configure()) to take the new limits"
            )

    def _on_shutdown(self) -> None:
        self._close()

    def _write(self, command: Command) -> None:
        seq = self._next_seq()
        frame = P.encode(P.CommandMsg(command), seq)
        self._pending = (seq, frame)
        self._t_sent = time.monotonic()
        self._send(frame)

    def _read(self) -> GloveState:
        if self._pending is None:
            seq = self._next_seq()
            frame = P.encode(P.StateRequest(), seq)
        else:
            seq, frame = self._pending
            self._pending = None
            deadline = time.monotonic() + self.timeout_s
            msg = self._receive(seq, deadline)
            if isinstance(msg, P.StateMsg):
                # write -> read: includes whatever the caller did in between (e.g. its sleep), so it
                # is kept apart from the round-trip figures (benchmarks/control_loop.py measures those).
                self.stats.exchanges += 1
                return self._stamp(msg.state)
            if isinstance(msg, P.Nack):
                self.stats.nacks += 1
                raise HardwareError(f"device refused command {seq}: {msg.code.name}: {msg.message}")
            if msg is None:
                self.stats.timeouts += 1
            else:
                self.stats.unexpected += 1
            self.stats.retries += 1  # the first wait failed: re-send the same frame (same seq)
        msg = self._transact(frame, seq, (P.StateMsg,), self.timeout_s, "state exchange")
        return self._stamp(msg.state)

    def _stamp(self, st: GloveState) -> GloveState:
        return GloveState(
            st.timestamp_s,
            st.efforts,
            st.joint_deg,
            st.fsr_n,
            st.accel_mps2,
            st.gyro_dps,
            st.faults,
            st.ack_seq,
            time.monotonic(),
        )

    def _send_safe(self, reason: str) -> None:
        if self._port is None:
            raise HardwareError("port not open; relying on the device's link watchdog")
        seq = self._next_seq()
        self._send(P.encode(P.Stop(1), seq))  # fire and forget: the link may be half dead

    # -- extras ---------------------------------------------------------------------------
    def heartbeat(self) -> P.HeartbeatAck:
        """Keep the device's watchdog fed while idle; returns its clock and faults."""
        self._expect("heartbeat", Lifecycle.INACTIVE, Lifecycle.ACTIVE)
        seq = self._next_seq()
        try:
            return self._transact(
                P.encode(P.Heartbeat(), seq), seq, (P.HeartbeatAck,), self.timeout_s, "heartbeat"
            )
        except Exception as exc:  # noqa: BLE001
            self._fail(f"heartbeat failed: {exc}")
            raise  # not reached: _fail raises (this tells the type checker so)

    def reconnect(self) -> Capabilities:
        """From ERROR (or any state but FINALIZED): reopen and handshake, with bounded attempts and
        exponential backoff; ends ACTIVE. Raises HardwareError when every attempt fails."""
        errors = []
        for attempt in range(self.reconnect_attempts):
            if self.lifecycle is Lifecycle.ERROR:
                self.recover()
            elif self.lifecycle in (Lifecycle.INACTIVE, Lifecycle.ACTIVE):
                self._close()
                self._lifecycle = Lifecycle.UNCONFIGURED
            elif self.lifecycle is Lifecycle.FINALIZED:
                raise HardwareError(
                    f"cannot reconnect a finalized backend ('{self.url}'); make a new one"
                )
            try:
                caps = self.configure()
                self.activate()
                self.stats.reconnects += 1
                return caps
            except HardwareError as exc:
                errors.append(str(exc))
                time.sleep(self.reconnect_backoff_s * (2**attempt))
        raise HardwareError(
            f"reconnect to '{self.url}' failed after {self.reconnect_attempts} attempts; "
            f"last: {errors[-1] if errors else '?'}"
        )

    def link_stats(self) -> dict:
        d = self.stats.to_dict()
        d.update({f"decoder_{k}": v for k, v in self.decoder.errors().items()})
        return d
