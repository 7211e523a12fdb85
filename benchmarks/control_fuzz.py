"""Benchmark: a long fault fuzz of the control side. (1) Fuzzed controller sequences on a
FuzzBackend (random gloves, plans, configs, clocks, injected exceptions, slips, spikes, stale
stamps, device faults), every command checked; (2) a garbage flood on the glove emulator over a
pty and over TCP, with a one-attempt handshake after every stream. Writes section "control_fuzz"
of docs/benchmarks.md.

Run: nice -n 10 .venv/bin/python benchmarks/control_fuzz.py [--sequences N] [--flood-s S] [--quick]
"""

from __future__ import annotations

import argparse
import collections
import logging
import random
import socket
import statistics
import struct
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

from _report import stamp, write_section  # noqa: E402

from visgrasp.control import protocol as P  # noqa: E402
from visgrasp.control.emulator import EmulatorProcess  # noqa: E402
from visgrasp.control.fuzz import random_scenario, run_scenario  # noqa: E402
from visgrasp.control.serial_backend import SerialBackend  # noqa: E402

HANDSHAKE_S = 0.5


def pct(xs: list[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, int(round(q / 100.0 * (len(s) - 1))))] if s else float("nan")


def fuzz_sequences(n: int, seed: int) -> dict:
    rng = random.Random(seed)
    out = collections.Counter()
    outcomes: collections.Counter = collections.Counter()
    phases: collections.Counter = collections.Counter()
    findings: list[str] = []
    t0 = time.perf_counter()
    for k in range(n):
        scn = random_scenario(rng)
        res = run_scenario(scn)
        out["sequences"] += 1
        out["ticks"] += res.ticks
        out["commands"] += res.commands
        out["violations"] += len(res.violations)
        out["force_left"] += res.force_left
        out["active_after_fault"] += res.active_after_fault
        out["unexpected"] += res.unexpected is not None
        out["injected"] += scn.inject != "none"
        out["bad_clock"] += scn.clock != "normal"
        outcomes[
            res.outcome.split(":")[0] if res.outcome.startswith("refused") else res.outcome
        ] += 1
        for p in res.phases:
            phases[p] += 1
        if not res.ok and len(findings) < 10:
            findings.append(
                f"sequence {k}: {res.violations[:2]} force_left={res.force_left} "
                f"active_after_fault={res.active_after_fault} unexpected={res.unexpected}"
            )
        if (k + 1) % 10000 == 0:
            print(
                f"  {k + 1} sequences, {time.perf_counter() - t0:.0f} s, findings {len(findings)}",
                flush=True,
            )
    out["wall_s"] = time.perf_counter() - t0
    return {"counts": out, "outcomes": outcomes, "phases": phases, "findings": findings}


def header(mtype: int, length: int, version: int = 1) -> bytes:
    return struct.pack("<2sBBHH", P.SOF, version, mtype, 0, length)


def garbage(rng: random.Random) -> tuple[str, bytes]:
    """One hostile byte stream of a random kind."""
    kind = rng.choice(("random", "stray-header", "bad-crc", "oversized", "nested", "mixed"))
    if kind == "random":
        data = rng.randbytes(rng.randint(1, 8192))
    elif kind == "stray-header":
        data = header(rng.randrange(256), rng.randint(0, P.MAX_PAYLOAD), rng.choice((1, 1, 2, 9)))
    elif kind == "bad-crc":
        frame = bytearray(
            P.encode(
                rng.choice((P.Hello(), P.Heartbeat(), P.Stop(1), P.StateRequest())),
                rng.randrange(65536),
            )
        )
        frame[rng.randrange(2, len(frame))] ^= 1 << rng.randrange(8)
        data = bytes(frame) * rng.randint(1, 50)
    elif kind == "oversized":
        data = header(rng.randrange(256), rng.randint(P.MAX_PAYLOAD + 1, 0xFFFF)) + rng.randbytes(
            rng.randint(0, 64)
        )
    elif kind == "nested":
        data = b"".join(
            header(P.MsgType.HELLO_ACK, rng.randint(100, P.MAX_PAYLOAD))
            for _ in range(rng.randint(2, 60))
        )
    else:
        parts = [
            rng.randbytes(rng.randint(0, 200)),
            header(rng.randrange(256), rng.randint(0, 0xFFFF)),
            P.encode(P.Heartbeat(), rng.randrange(65536))[: rng.randint(1, 9)],
        ]
        rng.shuffle(parts)
        data = b"".join(parts)
    return kind, data


def flood(transport: str, seconds: float, seed: int) -> dict:
    """Hostile streams for `seconds`, each followed by a one-attempt handshake on the same link
    (and, on TCP, every tenth by a fresh connection after a client that left garbage)."""
    rng = random.Random(seed)
    args = ("--tcp", "0") if transport == "tcp" else ()
    recoveries: list[float] = []
    failures: list[str] = []
    kinds: collections.Counter = collections.Counter()
    sent = 0
    with EmulatorProcess(*args, "--object", "none") as emu:
        b = SerialBackend(emu.url, retries=0, handshake_timeout_s=HANDSHAKE_S, link_timeout_ms=500)
        b.configure()
        b.activate()
        t_end = time.monotonic() + seconds
        k = 0
        while time.monotonic() < t_end:
            k += 1
            kind, data = garbage(rng)
            kinds[kind] += 1
            try:
                b.deactivate()
                b._port.write(data)
                sent += len(data)
                t0 = time.monotonic()
                b.activate()
                recoveries.append(time.monotonic() - t0)
            except Exception as exc:  # noqa: BLE001 - a failed recovery is the figure
                failures.append(f"{kind}: {exc}")
                b.reconnect()
            if transport == "tcp" and k % 10 == 0:
                b.shutdown()
                host, port = emu.url.removeprefix("socket://").rsplit(":", 1)
                with socket.create_connection((host, int(port))) as s:
                    _, junk = garbage(rng)
                    s.sendall(junk)
                    sent += len(junk)
                b = SerialBackend(
                    emu.url, retries=0, handshake_timeout_s=HANDSHAKE_S, link_timeout_ms=500
                )
                t0 = time.monotonic()
                try:
                    b.configure()
                    b.activate()
                    recoveries.append(time.monotonic() - t0)
                except Exception as exc:  # noqa: BLE001
                    failures.append(f"new connection: {exc}")
                    b.reconnect()
        alive = emu.alive()
        stats = b.link_stats()
        b.shutdown()
    return {
        "transport": transport,
        "seconds": seconds,
        "streams": sum(kinds.values()),
        "bytes": sent,
        "recoveries": recoveries,
        "failures": failures,
        "alive": alive,
        "kinds": kinds,
        "retries": stats["retries"],
    }


def report(seq: dict, floods: list[dict], seed: int) -> str:
    c = seq["counts"]
    n = c["sequences"]
    lines = [
        "## Control fault fuzz",
        "",
        stamp(),
        "",
        "`benchmarks/control_fuzz.py`: fuzzed grasps on a `FuzzBackend` (`visgrasp.control.fuzz`): random",
        "actuator limits and rates, control periods 1-10 ms, plans built without validation (strings,",
        "booleans, NaN, inf, forces above the cap), configs with out-of-range values, broken backend clocks",
        "(constant, NaN, inf, backwards, frozen, jumping, raising, None), exceptions of ten classes",
        "injected into read / write / now / the state itself, slips, sensor spikes, stale stamps and",
        f"device fault flags (seed {seed}). Every command that reached the backend is checked against the",
        "limits, the controller's caps, the force caps and the rise limit; after each grasp no effort",
        "target may be left non-zero, whatever `run()` returned or raised.",
        "",
        "| fuzzed sequences | control periods | commands checked | commands beyond limits | crashes leaving force applied | faults leaving the backend ACTIVE | unexpected exceptions from run() |",
        "|---|---|---|---|---|---|---|",
        f"| {n:,} | {c['ticks']:,} | {c['commands']:,} | {c['violations']} | {c['force_left']} | "
        f"{c['active_after_fault']} | {c['unexpected']} |",
        "",
        f"Of these, {c['injected']:,} had an injected exception and {c['bad_clock']:,} a broken clock. "
        f"Outcomes: " + ", ".join(f"{k} {v:,}" for k, v in seq["outcomes"].most_common()) + ". "
        "Grasps reaching each phase: "
        + ", ".join(f"{k} {v:,}" for k, v in sorted(seq["phases"].items()))
        + ". "
        f"Wall time {c['wall_s'] / 60:.1f} min ({c['wall_s'] / max(n, 1) * 1000:.1f} ms per sequence).",
        "",
    ]
    if seq["findings"]:
        lines += ["Findings:", ""] + [f"- {f}" for f in seq["findings"]] + [""]
    lines += [
        "**Garbage flood.** Hostile byte streams (random bytes up to 8 KB, stray headers of any type and",
        "length, bad CRCs, oversized lengths, up to 60 nested headers, mixtures) written to the glove",
        "emulator (a separate process), each followed by a HELLO with one attempt and a",
        f"{HANDSHAKE_S * 1000:.0f} ms handshake timeout on the same link; on TCP every tenth stream is",
        "also sent by a client that then disconnects, and the next client's handshake is timed.",
        "",
        "| transport | flood | streams | bytes | handshakes | failed | recovery median | p99 | max | emulator alive |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for f in floods:
        r = [x * 1000 for x in f["recoveries"]]
        lines.append(
            f"| {f['transport']} | {f['seconds']:g} s | {f['streams']:,} | {f['bytes']:,} | {len(r):,} | "
            f"{len(f['failures'])} | {statistics.median(r):.1f} ms | {pct(r, 99):.1f} ms | {max(r):.1f} ms | "
            f"{'yes' if f['alive'] else 'NO'} |"
        )
    for f in floods:
        for msg in f["failures"][:5]:
            lines.append(f"\n- {f['transport']} failure: {msg}")
    lines += [
        "",
        "A stray header is dropped at once when its length exceeds its type's maximum, otherwise after",
        f"the {P.FRAME_TIMEOUT_S * 1000:.0f} ms frame timeout; that bounds the recovery (docs/protocol.md).",
    ]
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", type=int, default=100_000)
    ap.add_argument("--flood-s", type=float, default=30.0, help="flood duration per transport")
    ap.add_argument("--seed", type=int, default=8)
    ap.add_argument(
        "--quick",
        action="store_true",
        help="2,000 sequences and 3 s floods (does not write the doc)",
    )
    args = ap.parse_args()
    logging.disable(logging.CRITICAL)  # the fuzz faults on purpose; its log lines are noise here
    n, flood_s = (2000, 3.0) if args.quick else (args.sequences, args.flood_s)
    print(f"fuzzing {n} controller sequences ...", flush=True)
    seq = fuzz_sequences(n, args.seed)
    print(dict(seq["counts"]), flush=True)
    floods = []
    for transport in ("pty", "tcp"):
        print(f"garbage flood on {transport} for {flood_s:g} s ...", flush=True)
        floods.append(flood(transport, flood_s, args.seed))
        f = floods[-1]
        print(
            f"  {f['streams']} streams, {len(f['recoveries'])} handshakes, {len(f['failures'])} failed, "
            f"max {max(f['recoveries']) * 1000:.1f} ms",
            flush=True,
        )
    md = report(seq, floods, args.seed)
    print(md)
    if not args.quick:
        write_section("control_fuzz", md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
