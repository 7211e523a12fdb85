"""SerialBackend against the emulator as a separate process: over a real pty, over socket:// on
127.0.0.1, and on loop://; kill and restart, retries, the device watchdog, refused commands."""

from __future__ import annotations

import time

import pytest

from visgrasp.control import protocol as P
from visgrasp.control.controller import ControllerConfig, SlipController
from visgrasp.control.serial_backend import SerialBackend
from visgrasp.control.types import Command, CommandMode, Fault, Lifecycle, Phase
from visgrasp.errors import HardwareError

serial = pytest.importorskip("serial")


def effort(b, value, phase=Phase.CLOSE):
    return Command(CommandMode.EFFORT, (value,) * b.capabilities.n_actuators, phase)


def exchange(b, value=1.0, n=1, period_s=0.0):
    st = None
    for _ in range(n):
        b.write(effort(b, value))
        st = b.read()
        if period_s:
            time.sleep(period_s)
    return st


def test_pty_handshake_and_grasp_with_the_controller(emulator):
    emu = emulator("--object", "wine glass")
    assert emu.path.startswith("/dev/pts/")
    # Generous watchdogs and reply timeout: this test is about the link, and the test machine may
    # be loaded (at load > 10 the emulator's reply missed the default 20 ms and was re-sent).
    with SerialBackend(emu.url, timeout_s=0.5, link_timeout_ms=500) as b:
        caps = b.capabilities
        assert (
            caps.n_actuators == 7
            and caps.device == "visgrasp-emulator"
            and caps.protocol_version == 1
        )
        assert b.device_link_timeout_ms == 500
        cfg = ControllerConfig.baseline(hold_s=0.3, watchdog_s=0.5, stale_s=0.5)
        glog = SlipController(b, cfg).run(grasp_type="cylinder")
        assert glog.outcome == "held", glog.error
        assert b.stats.exchanges >= len(glog) - 2
        assert b.stats.retries == 0 and b.decoder.crc_errors == 0
    assert b.lifecycle is Lifecycle.FINALIZED


def test_state_follows_commands_over_a_tcp_socket(emulator):
    emu = emulator("--tcp", "0", "--object", "none")
    assert emu.url.startswith("socket://127.0.0.1:")
    with SerialBackend(emu.url) as b:
        st = exchange(b, 2.0, n=40, period_s=0.003)  # no object: the SEAs settle on their targets
        idx = b.capabilities.index("index")
        assert st.efforts[idx] == pytest.approx(2.0, abs=0.2)
        assert st.ack_seq == b._tx_seq
        hb = b.heartbeat()
        assert hb.faults == Fault.NONE


@pytest.mark.parametrize("transport", ["pty", "tcp"])
def test_backend_survives_the_emulator_being_killed_and_restarted(emulator, tmp_path, transport):
    if transport == "pty":
        link = str(tmp_path / "glove")
        args = ("--link", link)
    else:
        args = ("--tcp", "0")
    emu = emulator(*args)
    b = SerialBackend(
        emu.url, timeout_s=0.05, retries=1, reconnect_attempts=8, reconnect_backoff_s=0.05
    )
    b.configure()
    b.activate()
    exchange(b, 1.0, n=5)
    emu.kill()
    t0 = time.monotonic()
    with pytest.raises(HardwareError, match="ERROR"):
        for _ in range(20):
            exchange(b, 1.0)
    assert time.monotonic() - t0 < 2.0  # bounded: timeouts x retries, not a hang
    assert b.lifecycle is Lifecycle.ERROR
    # Restart on the same path / port and reconnect.
    emu2 = emulator(*(args if transport == "pty" else ("--tcp", str(emu.port))))
    assert emu2.url == emu.url
    b.reconnect()
    assert b.lifecycle is Lifecycle.ACTIVE and b.stats.reconnects == 1
    st = exchange(b, 1.5, n=40)
    assert st.faults == Fault.NONE
    b.shutdown()


def test_lost_replies_are_retried(emulator):
    emu = emulator("--drop-every", "7")
    with SerialBackend(emu.url, timeout_s=0.02, retries=3) as b:
        exchange(b, 1.0, n=60)
        assert b.stats.retries >= 6
        assert b.lifecycle is Lifecycle.ACTIVE


def test_too_slow_device_ends_in_error_after_bounded_retries(emulator):
    emu = emulator("--delay-ms", "250")
    b = SerialBackend(emu.url, timeout_s=0.02, retries=2, handshake_timeout_s=1.0)
    b.configure()  # the handshake allows 1 s
    b.activate()
    t0 = time.monotonic()
    with pytest.raises(HardwareError, match="state exchange failed after 3 attempt"):
        exchange(b)
    assert time.monotonic() - t0 < 1.0
    assert b.lifecycle is Lifecycle.ERROR
    b.shutdown()


def test_device_watchdog_releases_when_the_host_goes_quiet(emulator):
    emu = emulator("--object", "none")
    with SerialBackend(emu.url, link_timeout_ms=100) as b:
        st = exchange(b, 3.0, n=40, period_s=0.003)
        assert st.efforts[2] > 2.5
        time.sleep(0.4)  # > 100 ms link timeout
        hb = b.heartbeat()
        assert hb.faults & Fault.WATCHDOG
        b2 = b.read()  # state request: the actuators have been released by the device
        assert b2.faults & Fault.WATCHDOG and b2.efforts[2] < 0.5
        with pytest.raises(HardwareError, match="LATCHED_STOP"):
            exchange(b, 1.0)
        assert b.lifecycle is Lifecycle.ERROR


def test_watchdog_fault_in_state_makes_the_controller_fault(emulator):
    emu = emulator("--object", "wine glass")
    with SerialBackend(emu.url, link_timeout_ms=20) as b:
        ctl = SlipController(b, ControllerConfig.baseline())
        ctl.prepare(grasp_type="cylinder")
        b.write(Command.release(7, Phase.OPEN))
        b.read()  # the reply to that command
        time.sleep(0.1)
        st = b.read()  # a fresh state request
        assert st.faults & Fault.WATCHDOG
        assert ctl.step(st, 0.0) is None and ctl.outcome == "fault"
        assert "WATCHDOG" in ctl.error and b.lifecycle is Lifecycle.ERROR


def test_stop_is_sent_on_failure_and_latches_the_device(emulator):
    emu = emulator("--object", "none")
    b = SerialBackend(emu.url)
    b.configure()
    b.activate()
    exchange(b, 2.0, n=20, period_s=0.003)
    b.emergency_stop("test stop")
    assert b.lifecycle is Lifecycle.ERROR
    # The STOP really went over the wire: ask the device directly on the still-open port.
    time.sleep(0.08)
    b._port.reset_input_buffer()
    b._port.write(P.encode(P.StateRequest(), 999))
    dec, frames, t_end = P.FrameDecoder(), [], time.monotonic() + 1.0
    while not frames and time.monotonic() < t_end:
        frames = [f for f in dec.feed(b._port.read(256)) if f.seq == 999]
    st = P.decode_payload(frames[0].type, frames[0].payload).state
    assert st.faults & Fault.ESTOP and st.efforts[2] < 0.3
    b.recover()
    b.configure()  # HELLO clears the latch, as documented
    assert b.read().faults == Fault.NONE
    b.shutdown()


def test_loop_url_frames_echo_and_handshake_fails_with_a_named_error():
    port = serial.serial_for_url("loop://", timeout=0.05)
    frame = P.encode(P.Heartbeat(), 12)
    port.write(frame + b"\x00noise" + P.encode(P.Stop(1), 13))
    dec = P.FrameDecoder()
    frames = dec.feed(port.read(200))
    assert [(f.seq, f.type) for f in frames] == [(12, P.MsgType.HEARTBEAT), (13, P.MsgType.STOP)]
    assert dec.bytes_skipped == 6
    port.close()
    b = SerialBackend("loop://", handshake_timeout_s=0.05, retries=1)
    t0 = time.monotonic()
    with pytest.raises(
        HardwareError, match="handshake .* failed after 2 attempt.*unexpected Hello"
    ):
        b.configure()
    assert time.monotonic() - t0 < 1.0
    assert b.lifecycle is Lifecycle.ERROR and b.stats.unexpected == 2


def test_bad_urls_name_the_problem():
    with pytest.raises(HardwareError, match="cannot open serial port '/dev/does-not-exist'"):
        SerialBackend("/dev/does-not-exist").configure()
    with pytest.raises(HardwareError, match="URL is empty"):
        SerialBackend("")


def test_cli_emulate_glove_is_registered(emulator):
    emu = emulator("emulate-glove", "--tcp", "0", "--object", "none", module="visgrasp.cli")
    with SerialBackend(emu.url) as b:
        assert b.capabilities.device == "visgrasp-emulator"


def test_controller_watchdog_stops_a_stalled_loop_over_the_link(emulator):
    emu = emulator("--object", "wine glass", "--delay-ms", "60")
    with SerialBackend(emu.url, timeout_s=0.2, handshake_timeout_s=1.0, link_timeout_ms=1000) as b:
        glog = SlipController(b, ControllerConfig.baseline(watchdog_s=0.02)).run(
            grasp_type="cylinder"
        )
        assert glog.outcome == "fault" and "control loop stalled" in glog.error
        assert b.lifecycle is Lifecycle.ERROR and "emergency stop" in b.error


def test_reconnect_gives_up_after_bounded_attempts(tmp_path):
    b = SerialBackend(
        str(tmp_path / "no-such-glove"), reconnect_attempts=3, reconnect_backoff_s=0.01
    )
    t0 = time.monotonic()
    with pytest.raises(
        HardwareError,
        match="reconnect to .* failed after 3 attempts; last: .*cannot open serial port",
    ):
        b.reconnect()
    assert time.monotonic() - t0 < 1.0
    assert b.lifecycle is Lifecycle.ERROR


@pytest.mark.parametrize(
    "args, message",
    [
        (["--object", "anvil"], "unknown object 'anvil'"),
        (["--period-ms", "0"], "--period-ms must be in"),
        (["--tcp", "70000"], "--tcp port must be in 0..65535"),
    ],
)
def test_emulator_user_errors(args, message):
    import subprocess
    import sys

    r = subprocess.run(
        [sys.executable, "-m", "visgrasp.control.emulator", *args],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and message in r.stderr and r.stderr.count("\n") == 1
