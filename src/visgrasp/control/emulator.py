"""Glove emulator: the firmware side of docs/protocol.md on a pseudo-terminal or a loopback socket.

`GloveDevice` turns received bytes into replies over the mock physics (link watchdog, latched
stop, limit checks, sequence checks); `serve_pty` / `serve_tcp` run it as a separate process
(`visgrasp emulate-glove` or `python -m visgrasp.control.emulator`).
"""

from __future__ import annotations

import argparse
import os
import select
import socket
import sys
import time
import tty
from dataclasses import dataclass, field
from pathlib import Path

from ..errors import HardwareError, InputError
from . import protocol as P
from .backend import check_command
from .sim import OBJECTS, GloveWorld, default_capabilities
from .types import Capabilities, Command, Fault

LINK_TIMEOUT_RANGE_MS = (20, 2000)
# Replies waiting for a host that does not read are kept up to this many bytes; later ones are
# dropped (counted), so memory stays bounded and the loop never blocks on a send.
MAX_BACKLOG_BYTES = 64 * 1024


@dataclass
class DeviceCounters:
    frames_ok: int = 0
    nacks: int = 0
    out_of_order: int = 0
    duplicates: int = 0
    unknown_type: int = 0
    bad_payload: int = 0
    version_errors: int = 0
    out_of_range: int = 0
    watchdog_trips: int = 0
    stops: int = 0
    replies_dropped: int = 0
    send_stalls: int = 0  # the host stopped reading for a link timeout: safe state
    disconnects: int = 0


@dataclass
class GloveDevice:
    """Firmware logic: `receive(data, now)` returns the reply bytes; `tick(now)` runs physics and the
    link watchdog. Faults (WATCHDOG, ESTOP, OVER_LIMIT) are latched until the next HELLO."""

    world: GloveWorld
    caps: Capabilities = field(default_factory=default_capabilities)
    drop_every: int = 0  # drop every Nth reply (to exercise host retries); 0: never
    reply_delay_s: float = 0.0  # answer this late (slow device)
    counters: DeviceCounters = field(default_factory=DeviceCounters)

    def __post_init__(self) -> None:
        self.decoder = P.FrameDecoder()
        self.session = False
        self.version = P.PROTOCOL_VERSION
        self.link_timeout_s = 0.1
        self.last_rx: float | None = None
        self.last_seq: int | None = None
        self.latched = Fault.NONE
        self.t_last: float | None = None
        self._replies = 0

    # -- time -----------------------------------------------------------------------------
    def tick(self, now: float) -> None:
        if self.t_last is None:
            self.t_last = now
        dt = min(0.5, max(0.0, now - self.t_last))
        self.t_last = now
        if dt > 0:
            self.world.step(dt)
        if self.session and self.last_rx is not None and now - self.last_rx > self.link_timeout_s:
            if not self.latched & Fault.WATCHDOG:
                self.counters.watchdog_trips += 1
                self.latched |= Fault.WATCHDOG
                self.world.release_all()

    def send_stalled(self, now: float) -> None:
        """The host has not read a reply for a link timeout: as good as a dead link, so the link
        watchdog fires (release, latch WATCHDOG) even while frames keep arriving."""
        self.tick(now)
        if self.session and not self.latched & Fault.WATCHDOG:
            self.counters.send_stalls += 1
            self.counters.watchdog_trips += 1
            self.latched |= Fault.WATCHDOG
            self.world.release_all()

    def disconnect(self) -> None:
        """The connection ended (TCP): release, forget the session and any half-received frame."""
        self.counters.disconnects += 1
        self.session = False  # a new connection must say HELLO again
        self.last_rx = None
        self.world.release_all()
        self.decoder.reset()  # one client's garbage must not stall the next one

    # -- bytes in, bytes out --------------------------------------------------------------
    def receive(self, data: bytes, now: float) -> bytes:
        """Bytes from the host at time `now` (b"" to just let time pass): the reply bytes.

        Also expires a half-received frame older than the decoder's frame timeout, so frames
        queued behind a stray header are answered at once."""
        self.tick(now)
        out = bytearray()
        for frame in self.decoder.feed(data, now):
            reply = self._handle(frame, now)
            if reply is None:
                continue
            self._replies += 1
            if self.drop_every and self._replies % self.drop_every == 0:
                self.counters.replies_dropped += 1
                continue
            out += reply
        return bytes(out)

    def _nack(self, seq: int, code: P.NackCode, text: str) -> bytes:
        self.counters.nacks += 1
        return P.encode(P.Nack(code, text[:200]), seq)

    def _state(self, seq: int) -> bytes:
        st = self.world.sense(self.latched)
        return P.encode(P.StateMsg(st), seq)

    def _handle(self, frame: P.Frame, now: float) -> bytes | None:
        c = self.counters
        if frame.version not in P.SUPPORTED_VERSIONS:
            c.version_errors += 1
            return self._nack(
                frame.seq,
                P.NackCode.UNSUPPORTED_VERSION,
                f"frame version {frame.version}; supported {P.SUPPORTED_VERSIONS}",
            )
        try:
            msg = P.decode_payload(frame.type, frame.payload)
        except P.ProtocolError as exc:
            if "unknown message type" in str(exc):
                c.unknown_type += 1
                return self._nack(frame.seq, P.NackCode.UNKNOWN_TYPE, str(exc))
            c.bad_payload += 1
            return self._nack(frame.seq, P.NackCode.BAD_PAYLOAD, str(exc))
        c.frames_ok += 1
        self.last_rx = now
        if isinstance(msg, P.Hello):
            common = [v for v in P.SUPPORTED_VERSIONS if msg.min_version <= v <= msg.max_version]
            if not common:
                return self._nack(
                    frame.seq,
                    P.NackCode.UNSUPPORTED_VERSION,
                    f"host speaks {msg.min_version}..{msg.max_version}; device {P.SUPPORTED_VERSIONS}",
                )
            lo, hi = LINK_TIMEOUT_RANGE_MS
            timeout_ms = min(hi, max(lo, msg.link_timeout_ms))
            self.version, self.link_timeout_s = max(common), timeout_ms / 1000.0
            self.session, self.last_seq, self.latched = True, None, Fault.NONE
            self.world.release_all()
            return P.encode(P.HelloAck(self.version, timeout_ms, self.caps), frame.seq)
        if isinstance(msg, (P.HelloAck, P.StateMsg, P.HeartbeatAck, P.Nack)):
            c.unknown_type += 1
            return self._nack(
                frame.seq,
                P.NackCode.UNKNOWN_TYPE,
                f"{type(msg).__name__} is a device-to-host message",
            )
        if isinstance(msg, P.Heartbeat):
            return P.encode(P.HeartbeatAck(int(self.world.t * 1e6), self.latched), frame.seq)
        if isinstance(msg, P.StateRequest):
            return self._state(frame.seq)
        if isinstance(msg, P.Stop):
            c.stops += 1
            self.world.release_all()
            self.latched |= Fault.ESTOP
            return self._state(frame.seq)
        # COMMAND
        if not self.session:
            return self._nack(frame.seq, P.NackCode.NOT_READY, "no HELLO yet")
        if self.latched:
            return self._nack(
                frame.seq,
                P.NackCode.LATCHED_STOP,
                f"safe state latched ({self.latched!r}); send HELLO to clear",
            )
        if self.last_seq is not None and frame.seq == self.last_seq:
            c.duplicates += 1
            return self._state(frame.seq)  # a retry: answer again, do not re-apply
        if self.last_seq is not None and not P.seq_newer(frame.seq, self.last_seq):
            c.out_of_order += 1
            return self._nack(
                frame.seq,
                P.NackCode.OUT_OF_ORDER,
                f"command seq {frame.seq} is not newer than {self.last_seq}",
            )
        cmd = msg.command
        problem = check_command(cmd, self.caps)  # the host backends' own rule
        if problem:
            c.out_of_range += 1
            self.world.release_all()
            self.latched |= Fault.OVER_LIMIT
            return self._nack(frame.seq, P.NackCode.OUT_OF_RANGE, problem)
        self.last_seq = frame.seq
        self.world.apply(Command(cmd.mode, cmd.targets, cmd.phase, frame.seq))
        return self._state(frame.seq)


# -- transports ---------------------------------------------------------------------------


def _pump(device: GloveDevice, fd: int, send_some, stop_after_s: float | None) -> str:
    """Serve one connection until EOF; returns why it ended.

    `fd` is non-blocking; `send_some(data)` writes what the transport takes now and returns the
    count. Replies wait in a bounded backlog, so a host that stops reading never blocks this
    loop: the device keeps ticking, its link watchdog keeps running, and a backlog that does not
    drain for a link timeout trips it.
    """
    t_end = None if stop_after_s is None else time.monotonic() + stop_after_s
    period = device.caps.control_period_s
    backlog = bytearray()
    stuck_since: float | None = None
    while True:
        if t_end is not None and time.monotonic() > t_end:
            return "time limit"
        r, w, _ = select.select([fd], [fd] if backlog else [], [], period)
        now = time.monotonic()
        if w:
            try:
                n = send_some(bytes(backlog[:65536]))
            except (BlockingIOError, InterruptedError):
                n = 0
            except OSError:
                return "write error"
            if n:
                del backlog[:n]
                stuck_since = None
        data = b""
        if r:
            try:
                data = os.read(fd, 4096)
            except (BlockingIOError, InterruptedError):
                data = b""
            except OSError:
                return "read error"
            else:
                if not data:
                    return "eof"
        reply = device.receive(data, now)  # with b"": ticks and expires a stale half frame
        if reply:
            if device.reply_delay_s > 0:
                time.sleep(device.reply_delay_s)
            if len(backlog) + len(reply) > MAX_BACKLOG_BYTES:
                device.counters.replies_dropped += 1
            else:
                backlog += reply
        if backlog:
            stuck_since = now if stuck_since is None else stuck_since
            if now - stuck_since > device.link_timeout_s:
                device.send_stalled(now)
        else:
            stuck_since = None


def serve_pty(
    device: GloveDevice, link: str | None = None, announce=print, stop_after_s: float | None = None
) -> None:
    """Open a pty pair, announce the slave path (and make `link` a symlink to it), serve forever."""
    master, slave = os.openpty()
    tty.setraw(slave)  # binary frames: no echo, no newline translation
    path = os.ttyname(slave)
    if link:
        tmp = f"{link}.tmp{os.getpid()}"
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(path, tmp)
        os.replace(tmp, link)
    announce(f"PTY {path}" + (f" LINK {link}" if link else ""))
    os.set_blocking(master, False)  # a host that stops reading fills the pty: never block on it

    def send_some(data: bytes) -> int:
        return os.write(master, data)

    # The slave stays open here too, so a host closing its side does not end the emulator.
    _pump(device, master, send_some, stop_after_s)


def serve_connection(
    device: GloveDevice, conn: socket.socket, stop_after_s: float | None = None
) -> str:
    """Serve one stream-socket connection until it ends; then the device forgets the session."""
    conn.setblocking(False)
    try:
        return _pump(device, conn.fileno(), conn.send, stop_after_s)
    finally:
        device.disconnect()


def serve_tcp(
    device: GloveDevice, port: int = 0, announce=print, stop_after_s: float | None = None
) -> None:
    """Listen on 127.0.0.1 only; serve one client at a time, forever (socket:// URLs)."""
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", port))
    srv.listen(1)
    announce(f"TCP 127.0.0.1:{srv.getsockname()[1]}")
    t_end = None if stop_after_s is None else time.monotonic() + stop_after_s
    while t_end is None or time.monotonic() < t_end:
        srv.settimeout(0.2)
        try:
            conn, _ = srv.accept()
        except TimeoutError:
            device.tick(time.monotonic())
            continue
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        try:
            serve_connection(
                device, conn, None if t_end is None else max(0.0, t_end - time.monotonic())
            )
        finally:
            conn.close()


# -- as a child process ------------------------------------------------------------------


class EmulatorProcess:
    """Start the emulator in a separate process and wait for its announcement.

    ``url`` is what a SerialBackend opens: the pty path (or its ``--link``), or
    ``socket://127.0.0.1:PORT`` with ``--tcp``. ``kill()`` ends it with SIGKILL (a crash, as far
    as the host can tell).
    """

    def __init__(
        self, *args: str, startup_timeout_s: float = 15.0, module: str = "visgrasp.control.emulator"
    ) -> None:
        import subprocess

        src = str(Path(__file__).resolve().parents[2])
        env = dict(os.environ)
        env["PYTHONPATH"] = src + os.pathsep + env.get("PYTHONPATH", "")
        self.args = args
        self.proc = subprocess.Popen(
            [sys.executable, "-m", module, *args],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=env,
        )
        self.line = self._first_line(startup_timeout_s)
        parts = self.line.split()
        self.path: str | None = None
        self.port: int | None = None
        if parts and parts[0] == "PTY":
            self.path = parts[1]
            self.url = parts[3] if len(parts) > 3 and parts[2] == "LINK" else parts[1]
        elif parts and parts[0] == "TCP":
            self.port = int(parts[1].rsplit(":", 1)[1])
            self.url = f"socket://{parts[1]}"
        else:
            self.kill()
            raise HardwareError(f"unexpected emulator announcement {self.line!r}")

    def _first_line(self, timeout_s: float) -> str:
        import selectors

        out, err_pipe = self.proc.stdout, self.proc.stderr
        if out is None or err_pipe is None:  # __init__ asks for both pipes
            self.kill()
            raise HardwareError("emulator was started without its stdout/stderr pipes")
        sel = selectors.DefaultSelector()
        sel.register(out, selectors.EVENT_READ)
        buf = b""
        deadline = time.monotonic() + timeout_s
        try:
            while b"\n" not in buf:
                left = deadline - time.monotonic()
                if left <= 0 or not sel.select(left):
                    self.kill()
                    raise HardwareError(f"emulator did not announce itself within {timeout_s:g} s")
                chunk = os.read(out.fileno(), 4096)
                if not chunk:
                    err = err_pipe.read().decode(errors="replace").strip()
                    self.kill()
                    raise HardwareError(f"emulator exited before announcing itself: {err}")
                buf += chunk
        finally:
            sel.close()
        return buf.split(b"\n", 1)[0].decode()

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def kill(self) -> None:
        import signal
        import subprocess

        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:  # pragma: no cover
            pass
        for f in (self.proc.stdout, self.proc.stderr):
            if f and not f.closed:
                f.close()

    def cpu_seconds(self) -> float:
        """User + system CPU seconds used so far by the emulator process (Linux /proc)."""
        fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def __enter__(self) -> EmulatorProcess:
        return self

    def __exit__(self, *exc) -> None:
        self.kill()


# -- command line -------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--tcp",
        type=int,
        metavar="PORT",
        help="listen on 127.0.0.1:PORT (0: any free port) instead of a pty",
    )
    p.add_argument(
        "--link", help="also make this path a symlink to the pty (stable across restarts)"
    )
    p.add_argument(
        "--object",
        default="wine glass",
        help=f"simulated object held: {', '.join(OBJECTS)}, or 'none'",
    )
    p.add_argument("--seed", type=int, default=0, help="sensor-noise seed")
    p.add_argument(
        "--period-ms", type=float, default=2.0, help="control period announced in the handshake"
    )
    p.add_argument(
        "--drop-every", type=int, default=0, help="drop every Nth reply (tests host retries)"
    )
    p.add_argument("--delay-ms", type=float, default=0.0, help="answer every frame this late")
    p.add_argument("--exit-after", type=float, default=None, help="stop after this many seconds")


def device_from_args(args) -> GloveDevice:
    if args.object == "none":
        obj = None
    elif args.object in OBJECTS:
        obj = OBJECTS[args.object]
    else:
        raise InputError(
            f"unknown object '{args.object}'; choose from {', '.join(OBJECTS)} or 'none'"
        )
    if not (0.1 <= args.period_ms <= 1000):
        raise InputError(f"--period-ms must be in [0.1, 1000], got {args.period_ms}")
    if args.drop_every < 0 or args.delay_ms < 0:
        raise InputError("--drop-every and --delay-ms must be >= 0")
    caps = default_capabilities(args.period_ms / 1000.0, device="visgrasp-emulator")
    return GloveDevice(
        GloveWorld(obj, caps, args.seed), caps, args.drop_every, args.delay_ms / 1000.0
    )


def run(args) -> int:
    device = device_from_args(args)

    def announce(line: str) -> None:
        print(line, flush=True)

    try:
        if args.tcp is not None:
            if not 0 <= args.tcp <= 65535:
                raise InputError(f"--tcp port must be in 0..65535, got {args.tcp}")
            serve_tcp(device, args.tcp, announce, args.exit_after)
        else:
            serve_pty(device, args.link, announce, args.exit_after)
    except OSError as exc:
        raise HardwareError(
            f"emulator could not open its {'socket' if args.tcp is not None else 'pty'}: {exc}"
        ) from None
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="visgrasp-emulate-glove", description=__doc__.splitlines()[0])
    add_arguments(p)
    args = p.parse_args(argv)
    try:
        return run(args)
    except (InputError, HardwareError) as exc:
        print(f"emulate-glove: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
