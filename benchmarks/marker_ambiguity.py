"""How often the planar (IPPE) ambiguity picks the wrong marker pose, with and without the IMU prior.

Random glove orientations (roll/pitch within +-45 deg of level, any yaw) kept when the marker's tilt
to the line of sight is 10-35 deg (the hard range), glasses pitched down 35 deg, a 2 cm marker
35-60 cm away (about 40-70 px), blur, sensor noise and JPEG compression; the
pose is 'wrong' when its normal is more than 5 deg off the truth. Writes section
"marker-ambiguity" of docs/benchmarks.md.

Run: .venv/bin/python benchmarks/marker_ambiguity.py [--n 300]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _report import stamp, write_section  # noqa: E402

from visgrasp.camera import Camera  # noqa: E402
from visgrasp.config import ArucoConfig  # noqa: E402
from visgrasp.detect.marker import marker_in_glove  # noqa: E402
from visgrasp.detect.sizing import ArucoSizer  # noqa: E402
from visgrasp.errors import MarkerError  # noqa: E402
from visgrasp.records import ImuReading  # noqa: E402
from visgrasp.sim.geometry import board_texture, camera_from_world, imu_for_marker, render_board  # noqa: E402

PITCH = 35.0


def normal_err_deg(rvec, r_true) -> float:
    n = cv2.Rodrigues(np.asarray(rvec, float))[0][:, 2]
    return math.degrees(math.acos(float(np.clip(n @ r_true[:, 2], -1, 1))))


def fpv_rows(dirs: list[str], rng) -> list[str]:
    """The same comparison on rendered FPV sets (pybullet), whose annotations hold the true pose."""
    import json

    rows = [
        "On rendered FPV sets (`visgrasp render`; the IMU derived from the true marker pose):",
        "",
        "| set | views | OpenCV corners, lowest error | edge-fit, lowest error | rule, exact IMU | rule, IMU 5 deg noise | flagged (no IMU) |",
        "|---|---|---|---|---|---|---|",
    ]
    cam = Camera.paper_default()
    for root in dirs:
        path = Path(root)
        if not (path / "annotations.json").is_file():
            continue
        ann = json.loads((path / "annotations.json").read_text())
        wrong = {"cv": 0, "low": 0, "imu": 0, "noisy": 0}
        n = flagged = 0
        for im in ann["images"]:
            img = cv2.imread(str(path / im["file"]))
            r_true = cv2.Rodrigues(np.array(im["marker"]["rvec"], float))[0]
            pitch = im.get("scene", {}).get("camera_pitch_deg", PITCH)
            imu = imu_for_marker(im["marker"]["rvec"], pitch)
            noisy = ImuReading(
                roll_deg=imu.roll_deg + rng.normal(0, 5),
                pitch_deg=imu.pitch_deg + rng.normal(0, 5),
                yaw_deg=imu.yaw_deg,
            )
            s = ArucoSizer(ArucoConfig(camera_pitch_down_deg=pitch), cam)
            s_cv = ArucoSizer(
                ArucoConfig(camera_pitch_down_deg=pitch, corner_refinement="opencv"), cam
            )
            try:
                ms = {
                    "cv": s_cv.detect_marker(img),
                    "low": s.detect_marker(img),
                    "imu": s.detect_marker(img, imu=imu),
                    "noisy": s.detect_marker(img, imu=noisy),
                }
            except MarkerError:
                continue
            n += 1
            flagged += ms["low"].ambiguous
            for k, m in ms.items():
                wrong[k] += normal_err_deg(m.rvec, r_true) > 5
        if n:
            rows.append(
                f"| {path.name} | {n} | {wrong['cv'] / n:.1%} | {wrong['low'] / n:.1%} | {wrong['imu'] / n:.1%} | "
                f"{wrong['noisy'] / n:.1%} | {flagged / n:.1%} |"
            )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--tilt",
        type=float,
        nargs=2,
        default=(10.0, 35.0),
        help="true tilt range to the line of sight, deg",
    )
    ap.add_argument(
        "--fpv", nargs="*", default=["tests/data/fpv"], help="rendered FPV sets to check as well"
    )
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    cam = Camera.paper_default()
    tex, board = board_texture(rect_cm=(1.0, 1.0), rect_offset_cm=(-9.0, -6.0), board_cm=(3.0, 3.0))
    sizer = ArucoSizer(ArucoConfig(), cam)
    cv_sizer = ArucoSizer(ArucoConfig(corner_refinement="opencv"), cam)
    r_cw = camera_from_world(PITCH)
    counts = {"cv_lowest": 0, "lowest": 0, "rule_imu": 0, "rule_noisy_imu": 0, "rule_no_imu": 0}
    ambiguous = {"rule_imu": 0, "rule_noisy_imu": 0, "rule_no_imu": 0}
    pos_err, cv_pos_err = [], []
    n_ok = 0
    tilts = []
    while n_ok < args.n:
        imu = ImuReading(
            roll_deg=rng.uniform(-45, 45),
            pitch_deg=rng.uniform(-45, 45),
            yaw_deg=rng.uniform(-180, 180),
        )
        # the marker sits on the glove as configured (aruco.marker_mount_yaw_deg)
        r_cm = (
            r_cw
            @ imu.rotation_world_from_glove()
            @ marker_in_glove(ArucoConfig().marker_mount_yaw_deg)
        )
        if (
            r_cm[:, 2] @ np.array([0, 0, 1.0]) > -0.2
        ):  # marker facing away from the glasses: not visible
            continue
        depth = rng.uniform(35, 60)
        u, v = rng.uniform(300, 980), rng.uniform(180, 540)
        t = np.array([(u - cam.cx) / cam.fx, (v - cam.cy) / cam.fy, 1.0]) * depth
        true_tilt = math.degrees(math.acos(abs(float(r_cm[:, 2] @ (-t / np.linalg.norm(t))))))
        if not args.tilt[0] <= true_tilt <= args.tilt[1]:
            continue
        rvec = cv2.Rodrigues(r_cm)[0].ravel()
        img = render_board(
            tex,
            board,
            rvec,
            t,
            cam,
            supersample=3,
            blur_sigma=rng.uniform(0.4, 1.2),
            noise_sigma=rng.uniform(1, 4),
            seed=int(rng.integers(1 << 30)),
        )
        ok, enc = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, int(rng.integers(80, 96))])
        img = cv2.imdecode(enc, cv2.IMREAD_COLOR)
        noisy = ImuReading(
            roll_deg=imu.roll_deg + rng.normal(0, 5),
            pitch_deg=imu.pitch_deg + rng.normal(0, 5),
            yaw_deg=imu.yaw_deg,
        )
        try:
            m_imu = sizer.detect_marker(img, imu=imu)
            m_noisy = sizer.detect_marker(img, imu=noisy)
            m_none = sizer.detect_marker(img, imu=None)
            m_cv = cv_sizer.detect_marker(img, imu=None)
        except MarkerError:
            continue
        n_ok += 1
        tilts.append(m_none.tilt_deg)
        # the lowest-reprojection pose is m_none's chosen one (no prior is used without an IMU)
        counts["lowest"] += normal_err_deg(m_none.rvec, r_cm) > 5
        counts["cv_lowest"] += normal_err_deg(m_cv.rvec, r_cm) > 5
        cv_pos_err.append(np.linalg.norm(np.array(m_cv.tvec_cm) - t) * 10)
        for key, m in (("rule_imu", m_imu), ("rule_noisy_imu", m_noisy), ("rule_no_imu", m_none)):
            counts[key] += normal_err_deg(m.rvec, r_cm) > 5
            ambiguous[key] += m.ambiguous
        pos_err.append(np.linalg.norm(np.array(m_imu.tvec_cm) - t) * 10)
    n = n_ok
    pe = np.array(pos_err)
    md = "\n".join(
        [
            "## Marker pose: the planar ambiguity (`benchmarks/marker_ambiguity.py`)",
            "",
            stamp(),
            f"{n} synthetic views of a 2 cm marker, 35-60 cm away, tilted {args.tilt[0]:.0f}-{args.tilt[1]:.0f} deg to the "
            "line of sight, glove roll/pitch within +-45 deg, glasses "
            f"pitched {PITCH:.0f} deg down, blur 0.4-1.2 px, noise 1-4 grey levels, JPEG q80-95; median apparent "
            f"tilt {np.median(tilts):.0f} deg. A pose is wrong when its normal is > 5 deg off the truth.",
            "",
            "| pose choice | wrong poses | flagged ambiguous |",
            "|---|---|---|",
            f"| OpenCV subpix corners, lowest reprojection error | {counts['cv_lowest'] / n:.1%} | - |",
            f"| edge-fit corners, lowest reprojection error | {counts['lowest'] / n:.1%} | - |",
            f"| visgrasp rule, exact IMU | {counts['rule_imu'] / n:.1%} | {ambiguous['rule_imu'] / n:.1%} |",
            f"| visgrasp rule, IMU with 5 deg noise | {counts['rule_noisy_imu'] / n:.1%} | {ambiguous['rule_noisy_imu'] / n:.1%} |",
            f"| visgrasp rule, no IMU (lowest error, flagged) | {counts['rule_no_imu'] / n:.1%} | {ambiguous['rule_no_imu'] / n:.1%} |",
            "",
            f"Marker position error with the exact-IMU rule: median {np.median(pe):.2f} mm, 95th percentile "
            f"{np.percentile(pe, 95):.2f} mm; with OpenCV's subpix corners: median {np.median(cv_pos_err):.2f} mm, "
            f"95th percentile {np.percentile(cv_pos_err, 95):.2f} mm.",
        ]
    )
    md += "\n\n" + "\n".join(fpv_rows(args.fpv, rng))
    write_section("marker-ambiguity", md)
    print(md)


if __name__ == "__main__":
    main()
