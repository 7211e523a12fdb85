"""The world fit's pitch scan at reduced step counts: the sizes it leads to against the scan at
full quality, and the cost of `ArucoSizer.measure_world` with each; writes section
"world-fit-scan" of docs/benchmarks.md.

With an IMU and a marker seen nearly face-on, `measure_world` turns world up in pitch to the
upright solid that explains the silhouette best: it fits the mask at 2.5 deg steps downhill from
the IMU's pitch, compares the fits' coverages and refits at the minimum of the parabola through
the best three. The scan's fits only rank coverages, so they can run cheaper searches
(`world_fit.FitQuality`) while the pitch found is refitted at full quality. A variant is kept only
if every size stays within BOUND of the full-quality scan's on every scene of the sets below.

Sets: the committed FPV photos (tests/data/fpv, their IMU readings, the marker as detected, the
mask GrabCut finds in the true box, as the pipeline measures it, and the oracle mask), the shipped
demo frame, and the three exact scene families of benchmarks/world_size.py (the table 1.5-5 cm,
0-15 cm and 0-30 cm below the marker; the default sizing config).

Run: .venv/bin/python benchmarks/world_fit_scan.py [--n-exact 80] [--rounds 3] [--quick]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from importlib import resources
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from _report import stamp, write_section  # noqa: E402

import visgrasp.detect.sizing as S  # noqa: E402
from visgrasp.config import ArucoConfig, SizingConfig  # noqa: E402
from visgrasp.detect.world_fit import SCAN_QUALITY, FitQuality  # noqa: E402
from visgrasp.detect.world_geometry import DiscBatch  # noqa: E402
from visgrasp.errors import VisgraspError  # noqa: E402

BOUND = 0.005  # largest relative size change a kept variant may make on any scene

Q11 = FitQuality(profile_bisect=11, largest_bisect=10)
# (label, the scan's quality, the centre refitted at it); the first is the reference (the
# package's default)
VARIANTS: list[tuple[str, FitQuality | None, bool]] = [
    ("full quality (the default)", None, True),
    ("profile radii 11 bisections, top/base discs 10, centre refitted", Q11, True),
    ("profile radii 11 bisections, top/base discs 10", Q11, False),
    ("the same, golden section 6 steps (`world_fit.SCAN_QUALITY`)", SCAN_QUALITY, False),
    (
        "profile radii 9, top/base discs 8, golden section 4 steps",
        FitQuality(profile_bisect=9, largest_bisect=8, golden_steps=4),
        False,
    ),
    (
        "profile radii 11, top/base discs 10, no axis search (the middle azimuth)",
        FitQuality(profile_bisect=11, largest_bisect=10, axis_search=False),
        False,
    ),
]


def fpv_cases(oracle: bool) -> list[tuple]:
    """(sizer, mask, category, marker) of the committed FPV photos' targets."""
    from visgrasp.detect.sizing import ArucoSizer, refine_mask_in_box
    from visgrasp.errors import MarkerError
    from visgrasp.eval.dataset import load_dataset

    ds = load_dataset(ROOT / "tests" / "data" / "fpv")
    sizer = ArucoSizer(camera=ds.camera)
    out = []
    for ann in ds:
        img = ds.load_image(ann)
        try:
            marker = sizer.detect_marker(img, imu=ann.imu)
        except MarkerError:
            continue
        t = ann.target
        if t.category not in S.WORLD_SHAPES:
            continue
        if oracle:
            mask = ds.object_mask(ann, t)
            if mask is None:
                continue
        else:
            mask = refine_mask_in_box(img, t.bbox_xyxy)
        out.append((sizer, mask, t.category, marker))
    return out


def demo_case() -> list[tuple]:
    from visgrasp.detect.sizing import segment_target
    from visgrasp.pipeline import Pipeline
    from visgrasp.records import ImuReading

    data = resources.files("visgrasp") / "data"
    img = cv2.imread(str(data / "demo_fpv.jpg"))
    imu = ImuReading.model_validate_json((data / "demo_imu.json").read_text())
    pipe = Pipeline()
    r = pipe.run(img, imu)
    mask = segment_target(img, r.target, pipe.config.sizing, False, [])
    return [(pipe.sizer, mask, r.target.category, r.marker)]


def exact_cases(n: int, seed: int, table_below_cm: tuple[float, float], stream: int) -> list:
    """The scenes of benchmarks/world_size.py's exact families (the same generator, seeds and
    random streams), sized with the default config."""
    import world_size as W

    from visgrasp.detect.sizing import ArucoSizer

    rng = np.random.default_rng([seed, stream])
    sizer = ArucoSizer(ArucoConfig(), W.CAM, SizingConfig())
    out = []
    while len(out) < n:
        sc = W._exact_scene(rng, table_below_cm)
        if sc is None:
            continue
        cat, mask, _true, px, _rvec, _t, imu, _up, _axis, _below = sc
        try:
            mk = sizer.pose_from_corners(px, 0, imu=imu)
        except VisgraspError:
            continue
        out.append((sizer, mask, cat, mk))
    return out


def measure(cases: list[tuple], rounds: int) -> dict:
    """Per variant: the sizes (None: a SizingError), the disc tests (`DiscBatch.inside_at`'s
    discs, a cost that does not depend on the machine's load) and the ms per mask (median over
    the rounds; the variants' order rotates from round to round)."""
    names = [v[0] for v in VARIANTS]
    sizes: dict[str, list] = {v: [] for v in names}
    discs: dict[str, list[int]] = {v: [] for v in names}
    ms: dict[str, list[float]] = {v: [] for v in names}
    saved = S.PITCH_SCAN_QUALITY, S.PITCH_SCAN_REFIT_CENTRE
    inside_at = DiscBatch.inside_at
    count = [0]

    def counting(self, axis, z, r, arc=None):
        if len(axis) <= self.CHUNK:  # the blocks of a larger call count themselves
            count[0] += len(axis)
        return inside_at(self, axis, z, r, arc)

    DiscBatch.inside_at = counting  # type: ignore[method-assign]
    try:
        for sizer, mask, cat, marker in cases:
            per: dict[str, list[float]] = {v: [] for v in names}
            for k in range(rounds):
                for j in range(len(VARIANTS)):
                    name, q, centre = VARIANTS[(j + k) % len(VARIANTS)]
                    S.PITCH_SCAN_QUALITY, S.PITCH_SCAN_REFIT_CENTRE = q, centre
                    count[0] = 0
                    t0 = time.perf_counter()
                    try:
                        got = sizer.measure_world(mask, cat, marker)
                    except VisgraspError:
                        got = None
                    per[name].append((time.perf_counter() - t0) * 1000.0)
                    if k == 0:
                        sizes[name].append(got)
                        discs[name].append(count[0])
            for name in names:
                ms[name].append(statistics.median(per[name]))
    finally:
        S.PITCH_SCAN_QUALITY, S.PITCH_SCAN_REFIT_CENTRE = saved
        DiscBatch.inside_at = inside_at  # type: ignore[method-assign]
    return {"sizes": sizes, "ms": ms, "discs": discs}


def _scanned(size) -> bool:
    return size is not None and any("deg in pitch" in n for n in size.notes)


def rows(label: str, res: dict) -> list[str]:
    ref = res["sizes"][VARIANTS[0][0]]
    out = []
    n_turned = sum(_scanned(s) for s in ref)
    d0 = max(1, sum(res["discs"][VARIANTS[0][0]]))
    for name, *_ in VARIANTS:
        got = res["sizes"][name]
        change, flips = [], 0
        for a, b in zip(ref, got):
            if (a is None) != (b is None):
                flips += 1
                continue
            if a is None:
                continue
            change.append(
                max(abs(b.width_cm / a.width_cm - 1.0), abs(b.height_cm / a.height_cm - 1.0))
            )
            flips += _scanned(a) != _scanned(b)
        worst = max(change) if change else 0.0
        ok = "yes" if worst <= BOUND and not flips else "no"
        out.append(
            f"| {label} | {len(ref)} ({n_turned} turned) | {name} | "
            f"{sum(res['discs'][name]) / d0:.3f} | "
            f"{statistics.mean(res['ms'][name]):.1f} | {max(res['ms'][name]):.1f} | "
            f"{100.0 * worst:.3f} | {sum(c > 1e-12 for c in change)} | {flips} | {ok} |"
        )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n-exact", type=int, default=80, help="scenes per exact family")
    ap.add_argument("--seed", type=int, default=5000, help="world_size.py's seed")
    ap.add_argument("--rounds", type=int, default=2, help="interleaved timing rounds per case")
    ap.add_argument("--quick", action="store_true", help="fewer scenes, not written to the page")
    args = ap.parse_args()
    if args.quick:
        args.n_exact, args.rounds = min(args.n_exact, 10), 1
    args.rounds = max(1, args.rounds)
    import world_size as W

    load0 = os.getloadavg()
    t_start = time.perf_counter()
    sets = [
        ("demo frame (GrabCut mask)", demo_case()),
        ("committed FPV set, GrabCut masks in the true boxes", fpv_cases(oracle=False)),
        ("committed FPV set, oracle masks", fpv_cases(oracle=True)),
        (
            "exact, table 1.5-5 cm below the marker",
            exact_cases(args.n_exact, args.seed, W.TABLE_ON, 0),
        ),
        (
            "exact, table free 0-15 cm below",
            exact_cases(args.n_exact, args.seed, W.TABLE_FREE, 1),
        ),
        (
            "exact, table free 0-30 cm below",
            exact_cases(args.n_exact, args.seed, W.TABLE_FREE_30, 2),
        ),
    ]
    table = []
    for label, cases in sets:
        res = measure(cases, args.rounds)
        table += rows(label, res)
        print("\n".join(table[-len(VARIANTS) :]), flush=True)
    load = os.getloadavg()
    minutes = (time.perf_counter() - t_start) / 60.0
    md = "\n".join(
        [
            "## World fit: the pitch scan at reduced step counts (`benchmarks/world_fit_scan.py`)",
            "",
            stamp(),
            f"Load average at the start {load0[0]:.1f} / {load0[1]:.1f} / {load0[2]:.1f}, at the "
            f"end {load[0]:.1f} / {load[1]:.1f} / {load[2]:.1f} (1 / 5 / 15 min, 2 cores shared "
            f"with other work); {minutes:.1f} min at niceness {os.nice(0)}. Each mask is measured "
            f"{args.rounds} times per variant, the variants interleaved; ms is the median per "
            "mask, averaged over the set (and its largest). Disc tests: the discs the fits test "
            "against the silhouette (`DiscBatch.inside_at`), summed over the set, against the "
            "full-quality scan's: the cost without the load's noise.",
            "",
            "The scan's fits rank coverages only; the pitch found is refitted at full quality. "
            "The centre's coverage is its full fit's unless the row says it is refitted at the "
            "cheaper quality (`sizing.PITCH_SCAN_REFIT_CENTRE`). "
            "Size change: the largest relative change of width or height against the full-quality "
            "scan on any scene of the set; flips: scenes where one scan turned world up and the "
            f"other did not (or one failed). Kept: every change within {100 * BOUND:.1f}% and no "
            "flip. Turned: scenes where the full-quality scan turned world up.",
            "",
            "| set | scenes | scan's step counts | disc tests vs full | measure_world ms (mean) | "
            "max ms | largest size change % | scenes changed | flips | within the bound |",
            "|---|---|---|---|---|---|---|---|---|---|",
            *table,
            "",
            "A variant is kept only if it is within the bound on every set and tests fewer discs "
            "than the full scan. The measure_world ms of one round per variant put the full "
            "scan first for every mask (its first call), so the disc tests are the cost to go by.",
        ]
    )
    if not args.quick:
        write_section("world-fit-scan", md)
    print(md)


if __name__ == "__main__":
    main()
