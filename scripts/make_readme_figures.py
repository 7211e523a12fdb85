"""Draw the README's pictures from a real pipeline run on the shipped demo frame (docs/img/*.png).

Usage: PYTHONPATH=src python scripts/make_readme_figures.py [OUT_DIR]   (default docs/img)
"""

from __future__ import annotations

import sys
from importlib.resources import files
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
WIDTH_PX = 720  # README pictures stay small: the overlay is downscaled to this width
TILE_PX = 400  # and each stage's tile to this one
# the six stages shown in the grid, in pipeline order
GRID = ("marker", "detect", "target", "size", "material", "plan")


def _fit(img: np.ndarray, width: int) -> np.ndarray:
    h, w = img.shape[:2]
    return cv2.resize(img, (width, round(h * width / w)), interpolation=cv2.INTER_AREA)


def _caption(img: np.ndarray, text: str) -> np.ndarray:
    out = img.copy()
    cv2.rectangle(out, (0, 0), (len(text) * 10 + 10, 22), (0, 0, 0), -1)
    cv2.putText(out, text, (5, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return out


def _save_png(img_bgr: np.ndarray, path: Path, colours: int = 256) -> Path:
    """A palette PNG (the rendered textures make full-colour PNGs ~4x larger)."""
    from PIL import Image

    rgb = Image.fromarray(cv2.cvtColor(img_bgr, cv2.COLOR_BGR2RGB))
    rgb.quantize(colors=colours, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE).save(
        path, optimize=True
    )
    return path


def make(out_dir: Path) -> list[Path]:
    import visgrasp
    from visgrasp import viz

    data = files("visgrasp") / "data"
    frame = cv2.imread(str(data / "demo_fpv.jpg"))
    imu = visgrasp.ImuReading.from_file(data / "demo_imu.json")
    pipe = visgrasp.Pipeline.default()
    seen: dict = {}
    for stage, record in pipe.step_through(frame, imu):
        seen[stage] = record
    result = seen["result"]
    # the material panel shows the CAM/CRF map, which the pipeline itself does not compute
    seg = pipe.material_classifier.segment(frame, result.target)
    # each tile is the part of the frame around the target and the marker, where the drawing is
    corners = np.asarray(result.marker.corners_px)
    x0, y0, x1, y1 = result.target.bbox_xyxy
    h, w = frame.shape[:2]
    cx0, cy0 = (
        int(max(0, min(x0, corners[:, 0].min()) - 60)),
        int(max(0, min(y0, corners[:, 1].min()) - 110)),
    )
    cx1, cy1 = w, h
    tiles = []
    for stage in GRID:
        if stage == "material":
            pic = viz.draw_material(frame, seg.estimate, result.target)[cy0:cy1, cx0:cx1]
        elif stage == "plan":
            pic = viz.hand_diagram(result.plan, height_px=360)
        else:
            pic = viz.draw_stage(frame, stage, seen[stage], seen)[cy0:cy1, cx0:cx1]
        tile = _fit(pic, TILE_PX)
        th = round(TILE_PX * (cy1 - cy0) / (cx1 - cx0))
        if tile.shape[0] != th:  # the hand diagram: centred on a tile of the same height
            pad = np.full((th, TILE_PX, 3), 32, np.uint8)
            tile = _fit(pic, min(TILE_PX, round(pic.shape[1] * th / pic.shape[0])))[:th]
            off = (TILE_PX - tile.shape[1]) // 2
            pad[
                (th - tile.shape[0]) // 2 : (th - tile.shape[0]) // 2 + tile.shape[0],
                off : off + tile.shape[1],
            ] = tile
            tile = pad
        tiles.append(_caption(tile, stage))
    grid = np.vstack([np.hstack(tiles[i : i + 2]) for i in range(0, len(tiles), 2)])
    out_dir.mkdir(parents=True, exist_ok=True)
    return [
        _save_png(_fit(viz.draw_overlay(frame, result), WIDTH_PX), out_dir / "overlay.png"),
        _save_png(grid, out_dir / "stages.png"),
    ]


if __name__ == "__main__":
    target = Path(sys.argv[1]) if len(sys.argv) > 1 else ROOT / "docs" / "img"
    for p in make(target):
        print(
            f"wrote {p.relative_to(ROOT) if p.is_relative_to(ROOT) else p} ({p.stat().st_size // 1024} KB)"
        )
