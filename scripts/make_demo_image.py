"""Picks the demo FPV frame shipped in src/visgrasp/data from the committed rendered set
(tests/data/fpv, made by `visgrasp render`), and writes an IMU reading consistent with it: the
glove orientation whose dorsal axis (the marker's normal) matches the rendered marker pose, seen
by glasses pitched down as in the scene. The frame is one where the default COCO detector finds
the target (a glass bottle).

Run: .venv/bin/python scripts/make_demo_image.py
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from visgrasp.sim.geometry import imu_for_marker

ROOT = Path(__file__).resolve().parent.parent
FPV = ROOT / "tests" / "data" / "fpv"
OUT = ROOT / "src" / "visgrasp" / "data"
FRAME = "000012.jpg"


def main() -> None:
    ann = json.loads((FPV / "annotations.json").read_text())
    image = next(im for im in ann["images"] if im["file"] == FRAME)
    imu = imu_for_marker(image["marker"]["rvec"], image["scene"]["camera_pitch_deg"])
    OUT.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(FPV / FRAME, OUT / "demo_fpv.jpg")
    (OUT / "demo_imu.json").write_text(imu.model_dump_json(indent=2, exclude_none=True) + "\n")
    target = next(o for o in image["objects"] if o["is_target"])
    print(
        f"demo frame {FRAME}: {target['name']}, true {target['size_cm'][0]:.1f} x {target['size_cm'][1]:.1f} cm, "
        f"{target['weight_g']:.0f} g; IMU {imu.roll_deg}, {imu.pitch_deg}, {imu.yaw_deg}"
    )


if __name__ == "__main__":
    main()
