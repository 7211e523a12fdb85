"""The photo check's settings on the photos they were chosen on (docs/detectors.md, "Photos without
a marker: the photo check"): bottles found and photos with another category, for a grid of
`detector.photo_check_min_score` x `detector.photo_check_threshold` and with the check off.
Labels: tests/data/photo_check_choice_labels.json (not the benchmark's real_photo_labels.json).
Prints only; never writes docs/benchmarks.md.

Run: nice -n 10 env PYTHONPATH=src .venv/bin/python benchmarks/photo_check_choice.py [--shared-data DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from detection import shared_data  # noqa: E402

from visgrasp.config import DetectorConfig  # noqa: E402
from visgrasp.detect.detector import build_detector  # noqa: E402
from visgrasp.detect.photo_check import ImageNetClassifier  # noqa: E402

LABELS = ROOT / "tests" / "data" / "photo_check_choice_labels.json"


def score(det, photos: list[tuple[str, object]]) -> tuple[int, int, int, int]:
    """(bottles found, bottles, photos with another category, photos counted for it)."""
    found = n = wrong = m = 0
    for truth, img in photos:
        cats = {d.category for d in det.detect(img)}
        if truth == "bottle":
            n += 1
            m += 1
            found += truth in cats
            wrong += bool(cats - {truth})
        elif truth == "none":
            m += 1
            wrong += bool(cats)
    return found, n, wrong, m


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared-data", default=None)
    ap.add_argument("--min-scores", nargs="+", type=float, default=[0.1, 0.2, 0.3])
    ap.add_argument("--thresholds", nargs="+", type=float, default=[0.3, 0.4, 0.5, 0.6, 0.7])
    args = ap.parse_args()
    data = shared_data(args.shared_data)
    if data is None:
        raise SystemExit("real photos not found (../shared/data or VISGRASP_SHARED_DATA)")
    labels = json.loads(LABELS.read_text())["photos"]
    photos = []
    for p in labels:
        img = cv2.imread(str(data / p["file"]))
        if img is None:
            raise SystemExit(f"cannot read {data / p['file']}")
        photos.append((p["category"], img))
    f, n, w, m = score(build_detector(DetectorConfig(photo_check="off")), photos)
    print(f"check off: bottles {f}/{n}, another category {w}/{m}", flush=True)
    clf = ImageNetClassifier()  # one load for the grid
    for lo in args.min_scores:
        for thr in args.thresholds:
            det = build_detector(
                DetectorConfig(photo_check_min_score=lo, photo_check_threshold=thr)
            )
            det.photo_check._classifier = clf
            f, n, w, m = score(det, photos)
            print(
                f"min {lo} threshold {thr}: bottles {f}/{n}, another category {w}/{m}", flush=True
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
