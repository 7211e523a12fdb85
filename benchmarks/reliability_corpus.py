"""Bad-input corpus of issue 8 run end to end, plus generated IMU readings, config values and image
arrays: counts tracebacks and silent wrong plans; writes section "reliability-corpus" of docs/benchmarks.md.

Run: .venv/bin/python benchmarks/reliability_corpus.py [--generated 3000] [--seed 0]
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import io
import random
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from _report import stamp, write_section  # noqa: E402

from visgrasp.cli import main as cli  # noqa: E402
from visgrasp.config import PipelineConfig  # noqa: E402
from visgrasp.errors import VisgraspError  # noqa: E402
from visgrasp.pipeline import Pipeline  # noqa: E402
from visgrasp.records import ImuReading  # noqa: E402


def _corpus():
    spec = importlib.util.spec_from_file_location(
        "reliability_corpus_tables", ROOT / "tests" / "test_reliability.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _cli_outcome(argv: list[str], fragment: str) -> str:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = cli(argv)
        except BaseException:  # noqa: BLE001 - counted
            return "traceback"
    text = err.getvalue().strip()
    if code == 0:
        return "silent (exit 0)"
    if "internal error" in text or "Traceback" in text:
        return "traceback"
    if len(text.splitlines()) != 1:
        return "not one line"
    return "one clear line" if fragment in text else "line lacks the cause"


def _api_outcome(fn, cls, fragment: str) -> str:
    try:
        fn()
    except VisgraspError as exc:
        if "\n" in str(exc):
            return "not one line"
        if not isinstance(exc, cls):
            return "other VisgraspError"
        return "one clear line" if fragment in str(exc) else "line lacks the cause"
    except BaseException:  # noqa: BLE001 - counted
        return "traceback"
    return "silent (accepted)"


def _random_json(rng: random.Random, depth: int = 0):
    kind = rng.randrange(9 if depth < 2 else 7)
    if kind == 0:
        return None
    if kind == 1:
        return rng.random() < 0.5
    if kind == 2:
        return rng.choice([0, 1, -1, 7, 10**6, -(10**12), 2**63 - 1, 10**400, -(10**400)])
    if kind == 3:
        return rng.choice(
            [0.0, -0.0, 1e-300, -1e-300, 1e300, float("nan"), float("inf"), float("-inf"), 0.5, 3.7]
        )
    if kind == 4:
        return rng.uniform(-1e4, 1e4)
    if kind == 5:
        return rng.choice(["", "nan", "inf", "1e999", "12", "flat", "\x00", "\x1b[31m", "true"])
    if kind == 6:
        return rng.choice([[], [0, 0, 0], [1, 0, 0, 0], [0.0] * 5, [float("nan")] * 3])
    if kind == 7:
        return [_random_json(rng, depth + 1) for _ in range(rng.randrange(5))]
    return {
        rng.choice(["a", "glass", "0", ""]): _random_json(rng, depth + 1)
        for _ in range(rng.randrange(3))
    }


def _generated(n: int, seed: int) -> dict[str, Counter]:
    """n random IMU mappings and n random single config values; every one must either be
    accepted (and then usable) or raise a one-line VisgraspError."""
    from visgrasp.camera import Camera

    rng = random.Random(seed)
    keys = [
        "roll_deg",
        "pitch_deg",
        "yaw_deg",
        "quaternion_wxyz",
        "accel_mps2",
        "gyro_dps",
        "timestamp_s",
        "x",
    ]
    imu: Counter = Counter()
    for _ in range(n):
        data = {rng.choice(keys): _random_json(rng) for _ in range(rng.randrange(4))}
        try:
            r = ImuReading.parse_input(data, "IMU reading")
            rot = r.rotation_world_from_glove()
            imu[
                "accepted, finite rotation"
                if np.all(np.isfinite(rot))
                else "accepted, NON-FINITE rotation"
            ] += 1
        except VisgraspError as exc:
            imu["one line" if "\n" not in str(exc) else "not one line"] += 1
        except BaseException:  # noqa: BLE001 - counted
            imu["traceback"] += 1
    cfg_fields = [
        (s, f)
        for s in PipelineConfig.model_fields
        for f in type(getattr(PipelineConfig(), s)).model_fields
    ]
    cfg: Counter = Counter()
    for _ in range(n):
        section, name = rng.choice(cfg_fields)
        try:
            c = PipelineConfig.from_dict({section: {name: _random_json(rng)}})
            if section == "camera" and c.camera.calibration_file is None:
                Camera.from_config(c.camera)
            cfg["accepted"] += 1
        except VisgraspError as exc:
            cfg["one line" if "\n" not in str(exc) else "not one line"] += 1
        except BaseException:  # noqa: BLE001 - counted
            cfg["traceback"] += 1
    return {"IMU mappings": imu, "config values": cfg}


def _random_images(pipe: Pipeline, n: int, seed: int) -> Counter:
    """Arrays of random shape and dtype through Pipeline.run: a VisgraspError or a run."""
    rng = np.random.default_rng(seed)
    out: Counter = Counter()
    dtypes = [
        np.uint8,
        np.uint16,
        np.int8,
        np.int32,
        np.float32,
        np.float64,
        bool,
        np.complex64,
        object,
    ]
    for _ in range(n):
        ndim = int(rng.integers(0, 5))
        shape = tuple(int(v) for v in rng.choice([0, 1, 3, 4, 63, 64, 100], size=ndim))
        dt = dtypes[int(rng.integers(len(dtypes)))]
        try:
            arr = np.zeros(shape, dt) if dt is not object else np.empty(shape, object)
            if dt in (np.float32, np.float64) and arr.size:
                arr.flat[0] = rng.choice([np.nan, np.inf, 2.0, 0.5])
        except (ValueError, MemoryError):
            continue
        try:
            pipe.run(arr, {"roll_deg": 0.0}, material="glass")
            out["ran"] += 1
        except VisgraspError as exc:
            out["one line" if "\n" not in str(exc) else "not one line"] += 1
        except BaseException:  # noqa: BLE001 - counted
            out["traceback"] += 1
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--generated", type=int, default=3000, help="random IMU mappings and config values, each"
    )
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    t0 = time.perf_counter()
    mod = _corpus()
    results: dict[str, Counter] = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        files = mod.write_corpus_files(tmp / "bad")
        results["visgrasp run"] = Counter(
            _cli_outcome(mod._argv(t, files), frag) for _, t, _, frag in mod.RUN_CASES
        )
        pipe = Pipeline.default()
        demo = mod.cv2.imread(mod.DEMO)
        arrays = mod._arrays(demo)
        results["Pipeline.run"] = Counter(
            _api_outcome(
                lambda im=im, imu=imu, m=m: pipe.run(
                    demo if im == "demo" else arrays[im], imu, material=m
                ),
                cls,
                frag,
            )
            for _, im, imu, m, cls, frag in mod.PIPELINE_CASES
        )
        results["PipelineConfig"] = Counter(
            _api_outcome(lambda d=d: PipelineConfig.from_dict(d), cls, frag)
            for _, d, cls, frag in mod.CONFIG_CASES
        )
        ev: Counter = Counter()
        for i, (_, corrupt, frag) in enumerate(mod.EVAL_CASES):
            root = mod._fpv_copy(tmp / f"set{i}")
            corrupt(root)
            ev[
                _cli_outcome(
                    [
                        "eval",
                        str(root),
                        "--detector",
                        "oracle",
                        "--material",
                        "given",
                        "--limit",
                        "1",
                        "--no-progress",
                    ],
                    frag,
                )
            ] += 1
        results["visgrasp eval"] = ev
        # grey frames must never plan less force than the colour frame
        imu = ImuReading.from_file(mod.DEMO_IMU)
        colour = pipe.run(demo, imu).plan.finger_forces_n
        grey: Counter = Counter()
        for img in mod._grey_variants(demo).values():
            r = pipe.run(img, imu)
            less = any(r.plan.finger_forces_n[f] < 0.95 * v for f, v in colour.items())
            warned = any(w.startswith("GRAYSCALE IMAGE") for w in r.warnings)
            grey[
                "SILENT WRONG PLAN"
                if less
                else ("conservative plan, warned" if warned else "plan, no warning")
            ] += 1
        results["grey frames (4 kinds)"] = grey
        gen = _generated(args.generated, args.seed)
        results[f"generated IMU mappings ({args.generated})"] = gen["IMU mappings"]
        results[f"generated config values ({args.generated})"] = gen["config values"]
        results["generated image arrays (300)"] = _random_images(pipe, 300, args.seed)
    wall = time.perf_counter() - t0

    bad_words = (
        "traceback",
        "silent (exit 0)",
        "silent (accepted)",
        "SILENT WRONG PLAN",
        "not one line",
        "NON-FINITE",
        "line lacks the cause",
        "other VisgraspError",
    )
    lines = [
        "## Reliability: bad-input corpus (`benchmarks/reliability_corpus.py`)",
        "",
        stamp(),
        "",
        "The table-driven corpus of `tests/test_reliability.py` (issue 8's reproducers and our own),",
        "run end to end, then generated inputs (seed "
        + str(args.seed)
        + "). A case passes with one line",
        "naming the cause (a `VisgraspError` subclass); accepted generated inputs must be usable.",
        "",
        "| surface | cases | outcomes | tracebacks / silent wrong |",
        "|---|---|---|---|",
    ]
    total_bad = 0
    for surface, c in results.items():
        n_bad = sum(v for k, v in c.items() if any(b in k for b in bad_words))
        total_bad += n_bad
        outcomes = ", ".join(f"{k}: {v}" for k, v in sorted(c.items()))
        lines.append(f"| {surface} | {sum(c.values())} | {outcomes} | {n_bad} |")
    lines += [
        "",
        f"Total cases {sum(sum(c.values()) for c in results.values())}, failing {total_bad}; "
        f"wall time {wall:.0f} s.",
    ]
    write_section("reliability-corpus", "\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
