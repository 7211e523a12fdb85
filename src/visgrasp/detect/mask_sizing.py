"""Mask sizing: the target's mask mapped into the marker plane and measured along its principal axes,
so angled spoons and forks are no longer measured by their bounding-box diagonal (scope item 7).

`measure_mask` takes a boolean mask (from the detector, or `refine_mask_in_box` = GrabCut inside the box).
"""

from __future__ import annotations

import numpy as np

from ..camera import Camera
from ..errors import SizingError
from ..records import MarkerPose, ObjectSize

MIN_MASK_PIXELS = 20

# Shape priors per COCO category for the depth correction of `measure_mask` (see its docstring):
# ("lathe", k): a solid of revolution (its axis: the long one, or the one nearer the marker's y
#   when it is squat) whose two silhouette ends along the axis sit k * width in front of / behind
#   each other (neck/rim radius + base radius over the width: bottles have narrow necks, cup
#   widths include the handle);
# ("round", 0): a ball; ("flat", t): a plate t cm thick lying in the plane; ("bowl", k): a bowl,
#   seen side-on (lathe with k) when its outline is elongated, else opening-on (no correction).
SHAPE_PRIORS: dict[str, tuple[str, float]] = {
    "bottle": ("lathe", 0.65),
    "vase": ("lathe", 0.8),
    "cup": ("lathe", 0.8),
    "wine glass": ("lathe", 0.8),
    "bowl": ("bowl", 0.5),
    "sports ball": ("round", 0.0),
    "apple": ("round", 0.0),
    "orange": ("round", 0.0),
    "spoon": ("flat", 0.2),
    "fork": ("flat", 0.2),
    "knife": ("flat", 0.2),
    "toothbrush": ("flat", 1.0),
    "cell phone": ("flat", 0.8),
    "remote": ("flat", 2.0),
    "book": ("flat", 2.0),
}


def _to_marker_plane(pts_px: np.ndarray, marker: MarkerPose, camera: Camera) -> np.ndarray:
    try:
        from .aruco import pixels_to_marker_plane
    except ImportError:  # the ArUco module is not there: same ray/plane intersection, done here
        import cv2

        rmat, _ = cv2.Rodrigues(np.asarray(marker.rvec, np.float64))
        t = np.asarray(marker.tvec_cm, np.float64)
        pc = camera.backproject_to_plane(pts_px, t, rmat[:, 2])
        return (pc - t) @ rmat
    return pixels_to_marker_plane(pts_px, marker, camera)


def _check_mask(mask: np.ndarray) -> np.ndarray:
    m = np.asarray(mask)
    if m.ndim != 2:
        raise SizingError(f"mask must be 2-D (H, W), got shape {m.shape}")
    m = m.astype(bool)
    if int(m.sum()) < MIN_MASK_PIXELS:
        raise SizingError(f"mask has {int(m.sum())} pixels; at least {MIN_MASK_PIXELS} are needed to measure it")
    return m


def principal_axes(xy: np.ndarray) -> np.ndarray:
    """Unit principal axes (2x2, rows: major, minor) of points (N,2) in the plane, by PCA."""
    c = xy - xy.mean(0)
    _, vecs = np.linalg.eigh(c.T @ c / max(1, len(c) - 1))
    major = vecs[:, 1]
    return np.stack([major, np.array([-major[1], major[0]])])


def _polygon_axes(polys: list[np.ndarray]) -> np.ndarray:
    """Principal axes of the area enclosed by polygons in the plane (exact second moments).

    Moments of the region itself, not of pixel samples: pixels sample the plane unevenly under
    perspective, which would turn the axes of a tilted object by a fraction of a degree.
    """
    import cv2

    m00 = m10 = m01 = m20 = m02 = m11 = 0.0
    for p in polys:
        if len(p) < 3:
            continue
        mo = cv2.moments(p.astype(np.float32))
        m00 += mo["m00"]
        m10, m01 = m10 + mo["m10"], m01 + mo["m01"]
        m20, m02, m11 = m20 + mo["m20"], m02 + mo["m02"], m11 + mo["m11"]
    if m00 <= 0:
        pts = np.concatenate(polys)
        return principal_axes(pts)
    cx, cy = m10 / m00, m01 / m00
    cov = np.array([[m20 / m00 - cx * cx, m11 / m00 - cx * cy], [m11 / m00 - cx * cy, m02 / m00 - cy * cy]])
    _, vecs = np.linalg.eigh(cov)
    major = vecs[:, 1]
    return np.stack([major, np.array([-major[1], major[0]])])


def measure_mask(mask: np.ndarray, marker: MarkerPose, camera: Camera, category: str | None = None) -> ObjectSize:
    """Width x height (cm) of a mask in the marker plane, along the mask's principal axes.

    The boundary pixels' centres are intersected with the marker plane (plus half a pixel per side),
    the principal axes come from PCA (second moments) of the mask's outline mapped into the plane, and the extents along them
    are the size; the extent along the axis nearer the marker's x axis is the width (Table 3's w).

    With ``category`` (a COCO name in SHAPE_PRIORS) the object's depth is corrected for: a solid
    seen obliquely throws a silhouette onto the marker plane that is longer than its orthographic
    projection, by its depth times the in-plane drift of the viewing ray per cm of depth
    (t = r_xy / r_z of the ray in the marker frame). Round sections shrink by sqrt(1 + t^2),
    upright containers lose k * width * |t| along their axis, flat objects thickness * |t|.
    """
    import cv2

    m = _check_mask(mask)
    h, w = m.shape
    if (w, h) != (camera.width, camera.height):
        camera = camera.scaled_to(w, h)
    contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        raise SizingError("mask has no contour")
    polys = [_to_marker_plane(c.reshape(-1, 2).astype(np.float64), marker, camera)[:, :2] for c in contours]
    axes = _polygon_axes(polys)
    proj = np.concatenate(polys) @ axes.T
    lo, hi = proj.min(0), proj.max(0)
    # Boundary pixel centres lie inside the object: along a grid axis the extreme centre is on
    # average half a pixel in from the true edge. Add that half pixel per side, measured in the
    # plane along each principal axis (its image direction sets how much of a pixel it is).
    ys, xs = np.nonzero(m)
    cpx = np.array([xs.mean(), ys.mean()])
    p3 = _to_marker_plane(np.array([cpx, cpx + [1.0, 0.0], cpx + [0.0, 1.0]]), marker, camera)[:, :2]
    jac_plane = np.column_stack([p3[1] - p3[0], p3[2] - p3[0]])  # cm per pixel step in u and v
    if abs(np.linalg.det(jac_plane)) < 1e-12:
        raise SizingError("the marker plane is seen edge-on at the mask")
    jac_img = np.linalg.inv(jac_plane)  # pixels per cm of the plane
    for k in range(2):
        d = jac_img @ axes[k]
        n_px = float(np.linalg.norm(d))
        half = 0.5 * float(np.max(np.abs(d / n_px))) / n_px
        lo[k] -= half
        hi[k] += half
    ext = hi - lo
    if not np.all(ext > 0):
        raise SizingError("mask is degenerate in the marker plane")
    if category is not None and category in SHAPE_PRIORS:
        ext = _depth_corrected(ext, axes, cpx, marker, camera, *SHAPE_PRIORS[category])
    # the extent along the axis nearer the marker x axis is the width
    if abs(axes[0, 0]) >= abs(axes[1, 0]):
        w_cm, h_cm = ext[0], ext[1]
    else:
        w_cm, h_cm = ext[1], ext[0]
    # one pixel of edge uncertainty at each end, in cm at the mask's centre
    px_cm = float(np.mean(np.linalg.norm(jac_plane, axis=0)))
    corners = []
    for a, b in ((lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1])):
        xy = a * axes[0] + b * axes[1]
        corners.append((float(xy[0]), float(xy[1]), 0.0))
    return ObjectSize(
        width_cm=float(w_cm),
        height_cm=float(h_cm),
        width_std_cm=px_cm * np.sqrt(2) * 0.5,
        height_std_cm=px_cm * np.sqrt(2) * 0.5,
        method="mask",
        depth_cm=float(np.linalg.norm(marker.tvec_cm)),
        corners_marker_cm=corners,
    )


def _depth_corrected(ext: np.ndarray, axes: np.ndarray, centre_px: np.ndarray, marker: MarkerPose,
                     camera: Camera, shape: str, k: float) -> np.ndarray:
    import cv2

    rmat, _ = cv2.Rodrigues(np.asarray(marker.rvec, np.float64))
    ray = rmat.T @ camera.rays(centre_px.reshape(1, 2))[0]  # viewing ray in the marker frame
    if abs(ray[2]) < 1e-6:
        return ext
    drift = ray[:2] / abs(ray[2])  # in-plane shift per cm of depth along the ray
    t = np.abs(axes @ drift)  # per principal axis
    out = ext.astype(np.float64).copy()
    if shape == "round":
        out = out / np.sqrt(1.0 + t**2)
    elif shape == "bowl" and max(ext) / min(ext) < 1.3:
        # seen into its opening: the rim, a circle parallel to the plane, sits about 0.2 of its
        # diameter in front of it and is magnified by the nearer depth
        dist = float(np.linalg.norm(marker.tvec_cm))
        return out / (1.0 + 0.2 * float(max(out)) / dist)
    elif shape in ("lathe", "bowl"):
        if max(out) / min(out) >= 1.3:  # elongated: bottles and glasses are long along their axis,
            ax = int(np.argmin(out) if shape == "bowl" else np.argmax(out))  # bowls across it
        else:  # squat: assume it stands upright, its axis nearer the marker's y
            ax = int(np.argmax(np.abs(axes[:, 1])))
        cr = 1 - ax
        out[cr] = out[cr] / np.sqrt(1.0 + t[cr] ** 2)
        out[ax] = out[ax] - k * out[cr] * t[ax]
    elif shape == "flat":
        out = out - k * t
    return np.maximum(out, 0.5 * ext)  # never more than halve a measurement on a prior


# A detector box touches its object on all four sides, so a mask spanning less than this share
# of the box along both axes is GrabCut losing the object (it does on grey frames, whose colour
# models degenerate: the demo bottle became a 21 x 6 px speck), not a measurement.
MIN_MASK_BOX_SPAN = 0.7


def refine_mask_in_box(
    image_bgr: np.ndarray, bbox_xyxy, iterations: int = 3, margin: float = 0.15, max_side_px: int | None = 200,
    notes: list[str] | None = None,
) -> np.ndarray:
    """The object's mask inside a detector box by GrabCut, as an (H, W) bool array.

    GrabCut runs on a crop around the box (the box plus ``margin`` of its size on each side) and
    the largest connected component is kept; if GrabCut finds nothing, or a component spanning
    less than MIN_MASK_BOX_SPAN of the box along both axes, the box itself is returned (and a
    note saying so is appended to ``notes``).
    A crop larger than ``max_side_px`` is segmented at that size and the mask scaled back (GrabCut's
    cost grows with the pixel count; None keeps full resolution).
    """
    import cv2

    img = np.asarray(image_bgr)
    if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
        raise SizingError(f"image must be HxWx3 uint8 BGR, got shape {img.shape} dtype {img.dtype}")
    H, W = img.shape[:2]
    x0, y0, x1, y1 = (float(v) for v in bbox_xyxy)
    x0, y0, x1, y1 = max(0.0, x0), max(0.0, y0), min(float(W), x1), min(float(H), y1)
    if not (x1 - x0 >= 3 and y1 - y0 >= 3):
        raise SizingError(f"box {tuple(bbox_xyxy)} is empty or outside the {W}x{H} image")
    mx, my = margin * (x1 - x0) + 4, margin * (y1 - y0) + 4
    cx0, cy0 = int(max(0, x0 - mx)), int(max(0, y0 - my))
    cx1, cy1 = int(min(W, np.ceil(x1 + mx))), int(min(H, np.ceil(y1 + my)))
    crop = np.ascontiguousarray(img[cy0:cy1, cx0:cx1])
    scale = 1.0
    if max_side_px is not None and max(crop.shape[:2]) > max_side_px:
        scale = max_side_px / max(crop.shape[:2])
    small = crop if scale == 1.0 else cv2.resize(crop, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    rect = (
        int((x0 - cx0) * scale), int((y0 - cy0) * scale),
        max(1, int(np.ceil((x1 - x0) * scale))), max(1, int(np.ceil((y1 - y0) * scale))),
    )
    gc = np.zeros(small.shape[:2], np.uint8)
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(0)  # GrabCut seeds its colour models by k-means: make the mask repeatable
    cv2.grabCut(small, gc, rect, bgd, fgd, int(iterations), cv2.GC_INIT_WITH_RECT)
    fg = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
    if scale != 1.0:
        up = cv2.resize(fg.astype(np.float32), (crop.shape[1], crop.shape[0]), interpolation=cv2.INTER_LINEAR)
        fg = up >= 0.5
    out = np.zeros((H, W), bool)
    if fg.sum() >= MIN_MASK_PIXELS:
        n, labels, stats, _ = cv2.connectedComponentsWithStats(fg.astype(np.uint8), connectivity=8)
        keep = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
        span_x = stats[keep, cv2.CC_STAT_WIDTH] / (x1 - x0)  # fg is back at the crop's resolution
        span_y = stats[keep, cv2.CC_STAT_HEIGHT] / (y1 - y0)
        if max(span_x, span_y) >= MIN_MASK_BOX_SPAN:
            out[cy0:cy1, cx0:cx1] = labels == keep
            return out
        why = f"spans {span_x:.0%} x {span_y:.0%} of the box"
    else:
        why = "found nothing"
    out[int(y0) : int(np.ceil(y1)), int(x0) : int(np.ceil(x1))] = True
    if notes is not None:
        notes.append(f"segmentation inside the target box failed (GrabCut {why}): the box itself was measured")
    return out
