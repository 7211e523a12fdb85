"""Benchmark: command/state round trip with the glove emulator over a real pty, the control-loop
rate the SlipController sustains on it (target 500 Hz), and the CPU it costs. Writes section
"control" of docs/benchmarks.md.

Run: .venv/bin/python benchmarks/control_loop.py [--quick]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

from _report import stamp, write_section  # noqa: E402

from visgrasp.control.controller import ControllerConfig, SlipController  # noqa: E402
from visgrasp.control.emulator import EmulatorProcess  # noqa: E402
from visgrasp.control.serial_backend import SerialBackend  # noqa: E402
from visgrasp.control.types import Command, CommandMode, Phase  # noqa: E402


def frame_sizes() -> tuple[int, int]:
    from visgrasp.control import protocol as P
    from visgrasp.control.types import GloveState

    cmd = P.encode(P.CommandMsg(Command(CommandMode.EFFORT, (0.0,) * 7)), 1)
    st = P.encode(P.StateMsg(GloveState(0.0, (0.0,) * 7, (0.0,) * 7, (0.0,) * 5)), 1)
    return len(cmd), len(st)


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(round(q / 100.0 * (len(s) - 1))))]


def round_trips(url: str, n: int) -> dict:
    """Back-to-back write(command) + read(state) pairs; returns ms statistics."""
    with SerialBackend(url, link_timeout_ms=1000) as b:
        cmd = Command(CommandMode.EFFORT, (0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0), Phase.HOLD)
        for _ in range(50):  # warm up
            b.write(cmd)
            b.read()
        rts = []
        for _ in range(n):
            t0 = time.perf_counter()
            b.write(cmd)
            b.read()
            rts.append((time.perf_counter() - t0) * 1000.0)
        stats = b.link_stats()
    return {
        "n": n,
        "median": statistics.median(rts),
        "p95": pct(rts, 95),
        "p99": pct(rts, 99),
        "max": max(rts),
        "mean": statistics.fmean(rts),
        "retries": stats["retries"],
        "crc": stats["decoder_crc"],
    }


def unpaced_rate(url: str, seconds: float) -> float:
    with SerialBackend(url, link_timeout_ms=1000) as b:
        cmd = Command(CommandMode.EFFORT, (0.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0), Phase.HOLD)
        n, t_end = 0, time.perf_counter() + seconds
        t0 = time.perf_counter()
        while time.perf_counter() < t_end:
            b.write(cmd)
            b.read()
            n += 1
        return n / (time.perf_counter() - t0)


def controller_loop(emu: EmulatorProcess, hold_s: float) -> dict:
    """A full SlipController grasp (baseline, wine glass) paced at the device's 2 ms period."""
    cfg = ControllerConfig.baseline(hold_s=hold_s)
    with SerialBackend(emu.url) as b:
        ctl = SlipController(b, cfg)
        cpu0, emu_cpu0, wall0 = time.process_time(), emu.cpu_seconds(), time.perf_counter()
        glog = ctl.run(grasp_type="cylinder", max_duration_s=hold_s + 10)
        wall = time.perf_counter() - wall0
        cpu, emu_cpu = time.process_time() - cpu0, emu.cpu_seconds() - emu_cpu0
        stats = b.link_stats()
    dts = [(b_ - a) * 1000.0 for a, b_ in zip(glog.t_s, glog.t_s[1:])]
    return {
        "outcome": glog.outcome,
        "error": glog.error,
        "ticks": len(glog),
        "wall_s": wall,
        "rate_hz": (len(glog) - 1) / (glog.t_s[-1] - glog.t_s[0]) if len(glog) > 1 else 0.0,
        "period_median_ms": statistics.median(dts),
        "period_p99_ms": pct(dts, 99),
        "period_max_ms": max(dts),
        "late_ticks": sum(d > 2 * glog.period_s * 1000.0 for d in dts),
        "overruns": glog.overruns,
        "host_cpu_pct": 100.0 * cpu / wall,
        "emulator_cpu_pct": 100.0 * emu_cpu / wall,
        "retries": stats["retries"],
        "timeouts": stats["timeouts"],
        "period_s": glog.period_s,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer samples (a smoke run)")
    ap.add_argument(
        "--no-write", action="store_true", help="print only; leave docs/benchmarks.md alone"
    )
    args = ap.parse_args()
    n_rt = 500 if args.quick else 5000
    hold = 1.0 if args.quick else 5.0

    with EmulatorProcess("--object", "none") as emu:
        pty_rt = round_trips(emu.url, n_rt)
        pty_max = unpaced_rate(emu.url, 1.0 if args.quick else 3.0)
    with EmulatorProcess("--tcp", "0", "--object", "none") as emu:
        tcp_rt = round_trips(emu.url, n_rt)
    with EmulatorProcess("--object", "wine glass") as emu:
        loop = controller_loop(emu, hold)

    load = os.getloadavg()
    md = [
        "## Control: glove link and control loop",
        "",
        stamp()
        + f" Load average at the end: {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} (1/5/15 min).",
        "",
        "Host: `SerialBackend` (pyserial); device: `visgrasp emulate-glove` as a separate process "
        "(the mock physics behind the firmware side of docs/protocol.md). "
        f"Frames: COMMAND {frame_sizes()[0]} bytes, STATE {frame_sizes()[1]} bytes (7 actuators, 5 FSRs).",
        "",
        "| measure | pty | socket:// 127.0.0.1 |",
        "|---|---|---|",
        f"| command/state round trip, median (ms) | {pty_rt['median']:.3f} | {tcp_rt['median']:.3f} |",
        f"| round trip p95 / p99 (ms) | {pty_rt['p95']:.3f} / {pty_rt['p99']:.3f} | {tcp_rt['p95']:.3f} / {tcp_rt['p99']:.3f} |",
        f"| round trip max (ms) | {pty_rt['max']:.3f} | {tcp_rt['max']:.3f} |",
        f"| exchanges measured (retries, CRC errors) | {pty_rt['n']} ({pty_rt['retries']}, {pty_rt['crc']}) | "
        f"{tcp_rt['n']} ({tcp_rt['retries']}, {tcp_rt['crc']}) |",
        f"| unpaced exchange rate (Hz) | {pty_max:.0f} | - |",
        "",
        f"SlipController on the pty, paced at the announced {loop['period_s'] * 1000:.0f} ms period "
        f"(target {1 / loop['period_s']:.0f} Hz), one baseline grasp of the simulated wine glass with a "
        f"{hold:g} s hold:",
        "",
        "| measure | value |",
        "|---|---|",
        f"| sustained loop rate (Hz) | {loop['rate_hz']:.1f} |",
        f"| tick interval median / p99 / max (ms) | {loop['period_median_ms']:.3f} / {loop['period_p99_ms']:.3f} / "
        f"{loop['period_max_ms']:.3f} |",
        f"| ticks later than 2 periods | {loop['late_ticks']} of {loop['ticks']} |",
        f"| host process CPU at that rate (% of one core) | {loop['host_cpu_pct']:.1f} |",
        f"| emulator process CPU (% of one core) | {loop['emulator_cpu_pct']:.1f} |",
        f"| link retries / timeouts | {loop['retries']} / {loop['timeouts']} |",
        f"| grasp outcome | {loop['outcome']}{' (' + loop['error'] + ')' if loop['error'] else ''} |",
        "",
        "The host CPU figure is the whole benchmark process (controller, safety gate, logging, pyserial) "
        "divided by wall time; the loop sleeps between periods (no busy wait).",
    ]
    text = "\n".join(md)
    print(text)
    if not args.no_write:
        write_section("control", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
