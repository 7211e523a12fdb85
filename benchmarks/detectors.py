"""Latency per 1280x720 frame of every detector backend that runs here, next to the paper's YOLOv4
(470 ms); writes section "detectors" of docs/benchmarks.md.

Only the default COCO SSD is a trained model. No YOLO or torchvision COCO weights can be fetched on
this machine, so the other rows are self-built: the torchvision architectures with random weights
(their compute is that of the trained models: same layers, same input size), and a small
YOLO-shaped ONNX network (a few strided convolutions feeding a full-size 8400 x 84 v8 head) that
compares cv2.dnn with onnxruntime on one graph and times letterbox + decode + NMS. None of these
say anything about accuracy: the tests check their decoding, not what they find.

Run: .venv/bin/python benchmarks/detectors.py [--runs 10] [--heavy-runs 3] [--skip-resnet]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
import warnings
from pathlib import Path

# As visgrasp's torch stages do (visgrasp.material, detect/torchvision_models): OpenMP threads that
# spin while they wait make torch many times slower on a busy CPU. Before torch is first imported.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from _report import stamp, write_section  # noqa: E402

from visgrasp.config import DetectorConfig  # noqa: E402
from visgrasp.detect.detector import build_detector  # noqa: E402

PAPER_YOLOV4_MS = 470


def frame() -> np.ndarray:
    """The shipped 1280x720 demo frame."""
    from importlib import resources

    from visgrasp.images import load_image

    img, _ = load_image(str(resources.files("visgrasp") / "data" / "demo_fpv.jpg"))
    assert img.shape[:2] == (720, 1280), img.shape
    return img


def time_ms(fn, runs: int) -> list[float]:
    fn()  # warm-up: allocation, lazy initialisation
    out = []
    for _ in range(runs):
        t = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t) * 1000.0)
    return out


def yolo_shaped_onnx(path: Path) -> None:
    """A small random conv net with a YOLOv8-layout head: (1, 84, 8400) from 80/40/20 grids at 640."""
    import torch
    from torch import nn

    class Net(nn.Module):
        def __init__(self):
            super().__init__()
            c = [3, 16, 32, 64, 64, 128, 128]
            self.stem = nn.Sequential(
                *[nn.Sequential(nn.Conv2d(c[i], c[i + 1], 3, 2, 1), nn.SiLU()) for i in range(3)]
            )  # /8 -> 80x80
            self.down1 = nn.Sequential(nn.Conv2d(64, 128, 3, 2, 1), nn.SiLU())  # 40x40
            self.down2 = nn.Sequential(nn.Conv2d(128, 128, 3, 2, 1), nn.SiLU())  # 20x20
            self.heads = nn.ModuleList([nn.Conv2d(ch, 84, 1) for ch in (64, 128, 128)])

        def forward(self, x):
            p3 = self.stem(x)
            p4 = self.down1(p3)
            p5 = self.down2(p4)
            outs = [h(p).flatten(2) for h, p in zip(self.heads, (p3, p4, p5))]
            y = torch.cat(outs, 2)  # (1, 84, 8400)
            box = torch.sigmoid(y[:, :4]) * 640.0
            return torch.cat([box, torch.sigmoid(y[:, 4:])], 1)

    torch.manual_seed(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            Net().eval(),
            torch.zeros(1, 3, 640, 640),
            str(path),
            dynamo=False,
            opset_version=13,
            input_names=["images"],
            output_names=["output0"],
        )


def torchvision_checkpoint(arch: str, path: Path) -> None:
    import torch

    from visgrasp.detect.torchvision_models import COCO_NUM_CLASSES, build_model

    torch.manual_seed(0)
    model = build_model(arch, COCO_NUM_CLASSES)
    torch.save({"state_dict": model.state_dict(), "architecture": arch}, path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument(
        "--heavy-runs", type=int, default=3, help="runs of the ResNet-50 torchvision models"
    )
    ap.add_argument("--skip-resnet", action="store_true")
    args = ap.parse_args()
    img = frame()
    rows: list[tuple[str, str, str, str, list[float], int]] = []
    load_before = os.getloadavg()[0]

    def add(backend, model, weights, input_note, cfg_or_det, runs, detect=None):
        det = build_detector(cfg_or_det) if isinstance(cfg_or_det, DetectorConfig) else cfg_or_det
        fn = detect or (lambda: det.detect(img))
        ms = time_ms(fn, runs)
        rows.append((backend, model, weights, input_note, ms, runs))
        print(f"{backend:12s} {model:42s} median {statistics.median(ms):8.1f} ms", flush=True)

    add(
        "ssd-mobilenet-v2",
        "COCO SSD-MobileNetV2 (TF OD API)",
        "trained (COCO)",
        "300x300",
        DetectorConfig(),
        args.runs,
    )

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        onnx_path = tmp / "yolo_shaped.onnx"
        yolo_shaped_onnx(onnx_path)
        # a threshold every random row passes: decode + NMS run on the full 8400-row head
        base = dict(
            backend="yolo-onnx", model_path=onnx_path, score_threshold=0.0, max_detections=50
        )
        try:
            import onnxruntime  # noqa: F401

            runtimes = ["opencv", "onnxruntime"]
        except ImportError:
            print("onnxruntime not installed: skipped")
            runtimes = ["opencv"]
        # interleaved, so that both runtimes see the same load on a shared machine
        dets = {
            rt: build_detector(DetectorConfig(**base, user_model={"runtime": rt}))
            for rt in runtimes
        }
        samples: dict[str, list[float]] = {rt: [] for rt in runtimes}
        for d in dets.values():
            d.detect(img)
        for _ in range(args.runs):
            for rt, d in dets.items():
                t0 = time.perf_counter()
                d.detect(img)
                samples[rt].append((time.perf_counter() - t0) * 1000.0)
        for rt in runtimes:
            model = "YOLO-shaped 6-conv net, v8 head 84x8400" if rt == "opencv" else "same graph"
            rows.append(
                (
                    "yolo-onnx",
                    f"{model}, {'cv2.dnn' if rt == 'opencv' else 'onnxruntime'}",
                    "random (self-built)",
                    "640x640 letterbox",
                    samples[rt],
                    args.runs,
                )
            )
            print(f"yolo-onnx {rt:12s} median {statistics.median(samples[rt]):8.1f} ms", flush=True)

        # decode + NMS alone on a full-size v8 head, to separate it from the network
        from visgrasp.detect.categories import COCO80, CategoryMapper
        from visgrasp.detect.yolo import LetterboxTransform, decode

        rng = np.random.default_rng(0)
        head = (
            rng.random((1, 84, 8400), dtype=np.float32)
            * np.array([640] * 4 + [1] * 80, np.float32)[None, :, None]
        )
        mapper = CategoryMapper(DetectorConfig(score_threshold=0.5), dict(enumerate(COCO80)))
        t = LetterboxTransform.fit(1280, 720, (640, 640))

        def decode_only():
            b, s, c = decode(head, "v8", (640, 640))
            mapper.to_detections(t.to_frame(b), s, c, (1280, 720), "bench")

        ms = time_ms(decode_only, max(args.runs, 20))
        rows.append(
            (
                "(decode)",
                "decode + map + NMS of an 84x8400 v8 head",
                "-",
                "-",
                ms,
                max(args.runs, 20),
            )
        )

        archs = [
            ("ssdlite320_mobilenet_v3_large", args.runs, "320x320"),
            ("fasterrcnn_mobilenet_v3_large_320_fpn", args.runs, "min side 320"),
            ("fasterrcnn_mobilenet_v3_large_fpn", args.runs, "min side 800"),
        ]
        if not args.skip_resnet:
            archs += [
                ("retinanet_resnet50_fpn", args.heavy_runs, "min side 800"),
                ("fcos_resnet50_fpn", args.heavy_runs, "min side 800"),
                ("fasterrcnn_resnet50_fpn", args.heavy_runs, "min side 800"),
            ]
        for arch, runs, note in archs:
            ckpt = tmp / f"{arch}.pt"
            torchvision_checkpoint(arch, ckpt)
            cfg = DetectorConfig(backend="torchvision", model_path=ckpt)
            add("torchvision", arch, "random (self-built)", note, cfg, runs)
            ckpt.unlink()

    import torch

    lines = [
        "## Detector backends: latency per 1280x720 frame (`benchmarks/detectors.py`)",
        "",
        stamp(),
        f"Frame: the shipped demo (`src/visgrasp/data/demo_fpv.jpg`); median of the runs after one warm-up; "
        f"torch {torch.__version__} with {torch.get_num_threads()} threads, OMP_WAIT_POLICY={os.environ.get('OMP_WAIT_POLICY', 'unset')}. "
        f"The machine is shared: 1-minute load average {load_before:.1f} at the start, {os.getloadavg()[0]:.1f} at the end "
        "(on 2 cores), so these figures are upper bounds of what an idle machine gives.",
        "",
        "Only the COCO SSD is a trained model. No trained YOLO or torchvision weights can be fetched here: the "
        "torchvision rows are the real architectures with random weights (the same layers and input sizes, so "
        "the same compute as trained models; post-processing may differ a little with the number of boxes), the "
        "YOLO rows a small self-built network with a full-size v8 head (for cv2.dnn vs onnxruntime on one graph "
        "and the letterbox/decode/NMS overhead, not the cost of a real YOLO; its score threshold is 0, so all "
        "8400 rows go through NMS, the worst case). They count for correctness only "
        "(tests/detect/test_yolo.py, test_torchvision.py), not for accuracy.",
        "",
        "| backend | model | weights | input | median ms | mean ms | max ms | runs |",
        "|---|---|---|---|---|---|---|---|",
        f"| (paper) | YOLOv4, COCO (Table 6, E5-1260 CPU) | trained | not given | {PAPER_YOLOV4_MS} |  |  |  |",
    ]
    for backend, model, weights, note, ms, runs in rows:
        lines.append(
            f"| {backend} | {model} | {weights} | {note} | {statistics.median(ms):.1f} | "
            f"{statistics.mean(ms):.1f} | {max(ms):.1f} | {runs} |"
        )
    write_section("detectors", "\n".join(lines) + "\n")
    print("wrote section 'detectors' of docs/benchmarks.md")


if __name__ == "__main__":
    main()
