"""Benchmark: glove orientation from a raw 9-DoF window, visgrasp's EKF against the `ahrs` package's
EKF and `imufusion`'s AHRS, on synthetic windows from known rotations. Writes section "imu-fusion".

Run: .venv/bin/python benchmarks/imu_fusion.py [--seeds 20]

The libraries are optional here: a missing one is reported as such. Every method gets the same
gyro bias (estimated by visgrasp.physics.imu.gyro_bias on the still first 0.4 s) and the same
magnetometer calibration; both EKFs take the magnetic dip from the first sample (visgrasp measures
it and hands it to ahrs, which needs it given).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "src"))

from _report import stamp, write_section  # noqa: E402

from visgrasp.physics.imu import gyro_bias, orientation_from_window, rpy_deg, synthetic_window  # noqa: E402
from visgrasp.records import ImuCalibration, ImuWindow  # noqa: E402


def _err(est, truth):
    return [abs(((a - b + 180.0) % 360.0) - 180.0) for a, b in zip(est, truth)]


def own(win, bias):
    r = orientation_from_window(win, ImuCalibration(gyro_bias_rps=tuple(bias)), method="visgrasp")
    return (r.roll_deg, r.pitch_deg, r.yaw_deg)


def with_ahrs(win, bias):
    import ahrs  # noqa: F401  (ImportError -> reported as not available)

    r = orientation_from_window(win, ImuCalibration(gyro_bias_rps=tuple(bias)), method="ahrs")
    return (r.roll_deg, r.pitch_deg, r.yaw_deg)


def with_imufusion(win, bias):
    import imufusion

    a = imufusion.Ahrs()
    a.set_settings(imufusion.AhrsSettings(convention=imufusion.CONVENTION_NWU))
    a.set_sample_period(0.01)
    for s in win.samples:
        a.update(
            np.degrees(np.asarray(s.gyro_rps) - bias),
            np.asarray(s.accel_mps2) / 9.81,
            np.asarray(s.mag_ut),
        )
    return rpy_deg(np.asarray(a.get_quaternion()))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    methods = {
        "visgrasp OrientationEkf (method='visgrasp')": own,
        "ahrs.filters.EKF (method='ahrs', the default when installed)": with_ahrs,
        "imufusion.Ahrs (complementary filter, not used)": with_imufusion,
    }
    versions = {}
    for mod in ("ahrs", "imufusion", "numpy"):
        try:
            from importlib.metadata import version

            versions[mod] = version(mod)
        except Exception:
            versions[mod] = "not installed"
    rows = {}
    for name, fn in methods.items():
        errs, t, note = [], 0.0, ""
        for seed in range(args.seeds):
            win, truth = synthetic_window(seed=seed)
            bias = gyro_bias(ImuWindow(samples=win.samples[:40]))
            t0 = time.perf_counter()
            try:
                est = fn(win, bias)
            except ImportError as exc:
                note = f"not available: {exc}"
                break
            t += time.perf_counter() - t0
            errs.append(_err(est, truth))
        rows[name] = (np.array(errs), t / max(1, len(errs)), note)
    lines = [
        "## IMU fusion (`benchmarks/imu_fusion.py`)",
        "",
        stamp()
        + f" numpy {versions['numpy']}, ahrs {versions['ahrs']}, imufusion {versions['imufusion']}.",
        "",
        f"{args.seeds} synthetic 3 s windows at 100 Hz (`visgrasp.physics.imu.synthetic_window`, seeds 0..{args.seeds - 1}): "
        "still 0.5 s, a smooth rotation of up to ~70 deg/s per axis, still again; accel noise 0.03 m/s^2, gyro "
        "noise 0.002 rad/s with a constant bias, magnetometer noise 0.3 uT, field 48 uT at 60 deg dip. Error "
        "of the final roll / pitch / yaw against the known rotation, degrees. Same gyro bias for every method "
        "(estimated on the still start).",
        "",
        "| method | roll err mean / max | pitch err mean / max | yaw err mean / max | ms per window |",
        "|---|---|---|---|---|",
    ]
    for name, (e, t, note) in rows.items():
        if note or e.size == 0:
            lines.append(f"| {name} | {note or 'no result'} | | | |")
            continue
        lines.append(
            f"| {name} | {e[:, 0].mean():.2f} / {e[:, 0].max():.2f} | {e[:, 1].mean():.2f} / {e[:, 1].max():.2f} | "
            f"{e[:, 2].mean():.2f} / {e[:, 2].max():.2f} | {t * 1000:.0f} |"
        )
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        write_section("imu-fusion", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
