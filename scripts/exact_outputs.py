"""Every Pipeline.run result of a fixed set of frames, as JSON, to check that a speed-up leaves
the outputs as they were: run it once on the old source tree and once on the new, then compare.

    PYTHONPATH=<old>/src python scripts/exact_outputs.py dump old.json
    PYTHONPATH=src       python scripts/exact_outputs.py dump new.json
    python scripts/exact_outputs.py compare old.json new.json

The frames: the shipped demo frame, the committed FPV set (tests/data/fpv, its IMU readings when
it has them) and the first --trials trials of the paper protocol at --seed (default 3, a
validation seed; arms vision_slip and oracle_slip), whose trial outcomes are kept too. Timings
are left out; every other field of the result (target, size, material, weight, plan, warnings)
is compared, floats to --tol (relative, default 1e-9).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _result_record(res) -> dict:
    return res.model_dump(mode="json", exclude={"timings_ms"})


def dump(out: Path, n_trials: int, seed: int) -> None:
    import cv2

    from visgrasp.errors import VisgraspError
    from visgrasp.eval.dataset import load_dataset
    from visgrasp.pipeline import Pipeline
    from visgrasp.records import ImuReading
    from visgrasp.sim.e2e_trials import TrialSettings, run_trials

    records: list[dict] = []
    pipe = Pipeline.default()
    run0 = Pipeline.run

    def recording_run(self, image, imu=None, material=None):
        try:
            res = run0(self, image, imu, material)
        except VisgraspError as exc:
            records.append({"error": f"{type(exc).__name__}: {exc}"})
            raise
        records.append(_result_record(res))
        return res

    Pipeline.run = recording_run  # type: ignore[method-assign]
    data = ROOT / "src" / "visgrasp" / "data"
    frames: dict[str, list] = {}

    def frame(name: str, img, imu) -> None:
        records.clear()
        try:
            pipe.run(img, imu)
        except VisgraspError:
            pass
        frames[name] = list(records)

    imu = ImuReading.model_validate_json((data / "demo_imu.json").read_text())
    frame("demo", cv2.imread(str(data / "demo_fpv.jpg")), imu)
    ds = load_dataset(ROOT / "tests" / "data" / "fpv")
    for ann in ds:
        frame(f"fpv/{ann.file}", ds.load_image(ann), ann.imu)
    records.clear()
    st = TrialSettings(
        protocol="paper", seed=seed, arms=("vision_slip", "oracle_slip"), limit=n_trials
    )
    trials = run_trials(st, pipeline=pipe, progress=False)
    frames["trials/runs"] = list(records)
    frames["trials/outcomes"] = [t_dump(t) for t in trials]
    out.write_text(json.dumps(frames, indent=0, sort_keys=True))
    print(f"{len(frames)} entries written to {out}")


def t_dump(t) -> object:
    from dataclasses import asdict, is_dataclass

    return json.loads(json.dumps(asdict(t) if is_dataclass(t) else t, default=str))


def diff(a, b, tol: float, path: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return [f"{path}: keys {sorted(a.keys() ^ b.keys())} differ"]
        return [d for k in a for d in diff(a[k], b[k], tol, f"{path}.{k}")]
    if isinstance(a, list) and isinstance(b, list):
        if len(a) != len(b):
            return [f"{path}: {len(a)} items against {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in diff(x, y, tol, f"{path}[{i}]")]
    if isinstance(a, float) and isinstance(b, float):
        if math.isnan(a) and math.isnan(b):
            return []
        if abs(a - b) <= tol * max(1.0, abs(a), abs(b)):
            return []
        return [f"{path}: {a!r} against {b!r}"]
    return [] if a == b else [f"{path}: {a!r} against {b!r}"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("dump")
    d.add_argument("out", type=Path)
    d.add_argument("--trials", type=int, default=20)
    d.add_argument("--seed", type=int, default=3)
    c = sub.add_parser("compare")
    c.add_argument("old", type=Path)
    c.add_argument("new", type=Path)
    c.add_argument("--tol", type=float, default=1e-9)
    args = ap.parse_args()
    if args.cmd == "dump":
        if args.seed in (0, 1, 2):
            raise SystemExit("seeds 0-2 are the held-out figures: use a validation seed (3+)")
        dump(args.out, args.trials, args.seed)
        return 0
    old, new = (json.loads(p.read_text()) for p in (args.old, args.new))
    bad = diff(old, new, args.tol)
    n_runs = sum(len(v) for k, v in old.items() if k != "trials/outcomes")
    print(
        f"{n_runs} pipeline runs and {len(old.get('trials/outcomes', []))} trial outcomes compared"
    )
    for line in bad[:40]:
        print(line)
    print("identical" if not bad else f"{len(bad)} differences")
    return 0 if not bad else 1


if __name__ == "__main__":
    sys.exit(main())
