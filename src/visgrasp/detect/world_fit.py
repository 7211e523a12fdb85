"""The target's own size from its silhouette: the world fit (solids of revolution about world up,
balls, objects lying on the support) and the mask measured along its principal axes in a plane.

`measure_mask` measures a boolean mask (from the detector, or `sizing.refine_mask_in_box`) in the
marker plane; the lying fit measures it in the support plane. `sizing.ArucoSizer` drives both.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..camera import pixels_to_marker_plane as _to_marker_plane
from ..errors import SizingError
from ..records import MarkerPose, ObjectSize
from .world_geometry import DiscBatch, PreparedMask, mask_box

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


def _check_mask(mask: np.ndarray) -> np.ndarray:
    m = np.asarray(mask)
    if m.ndim != 2:
        raise SizingError(f"mask must be 2-D (H, W), got shape {m.shape}")
    m = m.astype(bool)
    n = int(np.count_nonzero(m))
    if n < MIN_MASK_PIXELS:
        raise SizingError(
            f"mask has {n} pixels; at least {MIN_MASK_PIXELS} are needed to measure it"
        )
    return m


def _contours(m: np.ndarray) -> tuple[list, np.ndarray, tuple[int, int]]:
    """The outer contours of a bool mask (frame coordinates), found on its box grown by a pixel of
    background rather than on the whole frame (the same points in the same order), with that crop
    and its origin."""
    import cv2

    x0, y0, x1, y1 = mask_box(m)
    h, w = m.shape
    ox, oy = max(0, x0 - 1), max(0, y0 - 1)
    sub = m[oy : min(h, y1 + 1), ox : min(w, x1 + 1)]
    contours, _ = cv2.findContours(
        sub.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE, offset=(ox, oy)
    )
    return list(contours), sub, (ox, oy)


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
    cov = np.array(
        [[m20 / m00 - cx * cx, m11 / m00 - cx * cy], [m11 / m00 - cx * cy, m02 / m00 - cy * cy]]
    )
    _, vecs = np.linalg.eigh(cov)
    major = vecs[:, 1]
    return np.stack([major, np.array([-major[1], major[0]])])


def measure_mask(
    mask: np.ndarray, marker: MarkerPose, camera: Camera, category: str | None = None
) -> ObjectSize:
    """Width x height (cm) of a mask in the marker plane, along the mask's principal axes.

    The boundary pixels' centres are intersected with the marker plane (plus half a pixel per side),
    the principal axes come from PCA (second moments) of the mask's outline mapped into the plane,
    and the extents along them are the size; the extent along the axis nearer the marker's x axis
    is the width (Table 3's w).

    With ``category`` (a COCO name in SHAPE_PRIORS) the object's depth is corrected for: a solid
    seen obliquely throws a silhouette onto the marker plane that is longer than its orthographic
    projection, by its depth times the in-plane drift of the viewing ray per cm of depth
    (t = r_xy / r_z of the ray in the marker frame). Round sections shrink by sqrt(1 + t^2),
    upright containers lose k * width * |t| along their axis, flat objects thickness * |t|.
    """

    m = _check_mask(mask)
    h, w = m.shape
    if (w, h) != (camera.width, camera.height):
        camera = camera.scaled_to(w, h)
    contours, sub, (ox, oy) = _contours(m)
    if not contours:
        raise SizingError("mask has no contour")
    polys = [
        _to_marker_plane(c.reshape(-1, 2).astype(np.float64), marker, camera)[:, :2]
        for c in contours
    ]
    axes = _polygon_axes(polys)
    proj = np.concatenate(polys) @ axes.T
    lo, hi = proj.min(0), proj.max(0)
    # Boundary pixel centres lie inside the object: along a grid axis the extreme centre is on
    # average half a pixel in from the true edge. Add that half pixel per side, measured in the
    # plane along each principal axis (its image direction sets how much of a pixel it is).
    ys, xs = np.nonzero(sub)  # the pixels in the frame's row-major order, as np.nonzero(m) has them
    cpx = np.array([(xs + ox).mean(), (ys + oy).mean()])
    p3 = _to_marker_plane(np.array([cpx, cpx + [1.0, 0.0], cpx + [0.0, 1.0]]), marker, camera)[
        :, :2
    ]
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


def _depth_corrected(
    ext: np.ndarray,
    axes: np.ndarray,
    centre_px: np.ndarray,
    marker: MarkerPose,
    camera: Camera,
    shape: str,
    k: float,
) -> np.ndarray:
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


# ------------------------------------------------------------------------------------------------
# World sizing: the object's own dimensions from its silhouette, the world's up and the marker.

# How each COCO category stands in the world (docs/decisions.md, "Size in the world"):
# "upright": a solid of revolution about world-up standing on its support (cup, bottle, glass, bowl);
# "round": a ball (the silhouette is a circular cone of rays); "lying": flat on its support plane.
WORLD_SHAPES: dict[str, str] = {
    "bottle": "upright",
    "vase": "upright",
    "cup": "upright",
    "wine glass": "upright",
    "bowl": "upright",
    "sports ball": "round",
    "apple": "round",
    "orange": "round",
    "spoon": "lying",
    "fork": "lying",
    "knife": "lying",
    "toothbrush": "lying",
    "cell phone": "lying",
    "remote": "lying",
    "book": "lying",
}


# categories whose wall curves in under the widest part, so that a view from above can hide the foot
ROUNDED_BASE = frozenset({"bowl"})


# Height over widest diameter of upright objects (a uniform range), for one whose top the frame
# cuts off: then the silhouette gives only a lower bound on the height. Typical of real objects:
# bottles 2-4.5 (a 500 mL PET bottle 6.5 x 21 cm, a wine bottle 7.5 x 30, a small vitamin bottle
# 4 x 8), wine glasses 1.5-3, cups and mugs 0.8-1.8, vases 1-3, bowls 0.3-0.45 (as
# BOWL_DEPTH_FRACTION's range).
HEIGHT_OVER_WIDTH: dict[str, tuple[float, float]] = {
    "bottle": (2.0, 4.5),
    "wine glass": (1.5, 3.0),
    "cup": (0.8, 1.8),
    "vase": (1.0, 3.0),
    "bowl": (0.3, 0.45),
}


# thickness of flat objects (cm), for the side wall a view from above adds to their outline
FLAT_THICKNESS_CM: dict[str, float] = {k: v[1] for k, v in SHAPE_PRIORS.items() if v[0] == "flat"}


def prepare_mask(mask, camera: Camera) -> PreparedMask:
    """The mask checked and the camera scaled to its size, once for all world fits of it.

    `fit_upright`, `fit_round` and `fit_lying` take either a mask or this; given this (made with
    the same camera) they reuse its signed distance and outline instead of recomputing them.
    """
    if isinstance(mask, PreparedMask):
        if mask.source_camera is camera:
            return mask
        mask = mask.mask
    m = _check_mask(mask)
    h, w = m.shape
    cam = camera if (w, h) == (camera.width, camera.height) else camera.scaled_to(w, h)
    return PreparedMask(m, cam, camera)


class _SignedDistance:
    """Signed distance (px) to a mask's outline, positive inside, sampled bilinearly at sub-pixel points.

    Pixel (i, j) covers [j - 0.5, j + 0.5] x [i - 0.5, i + 0.5]: distances between pixel centres are
    moved half a pixel so that zero is on the outline of the pixel area, not on boundary centres.
    """

    def __init__(
        self, mask: np.ndarray, pad: int = 4, bbox: tuple[int, int, int, int] | None = None
    ) -> None:
        import cv2

        if bbox is None:
            ys, xs = np.nonzero(mask)
            bbox = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
        h, w = mask.shape
        self.x0, self.y0 = max(0, bbox[0] - pad), max(0, bbox[1] - pad)
        x1, y1 = min(w, bbox[2] + pad), min(h, bbox[3] + pad)
        m = np.zeros(
            (y1 - self.y0 + 2, x1 - self.x0 + 2), np.uint8
        )  # a zero border: outside exists
        m[1:-1, 1:-1] = mask[self.y0 : y1, self.x0 : x1]
        self.x0, self.y0 = self.x0 - 1, self.y0 - 1
        d_in = cv2.distanceTransform(m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        d_out = cv2.distanceTransform(1 - m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
        sdf = np.where(m > 0, d_in - 0.5, 0.5 - d_out).astype(np.float32, copy=False)
        # a slanted or curved outline is a staircase of pixels, half a pixel either side of the true
        # edge; smoothing the (locally linear) distance over ~2 px follows the edge instead
        self.sdf = cv2.GaussianBlur(sdf, (0, 0), 1.0)
        self.offset = np.array([[float(self.x0)], [float(self.y0)]])  # (2, 1): subtracts (u, v)
        self._states: dict[float, np.ndarray] = {}
        self._corner_table: np.ndarray | None = None

    def __call__(self, uv: np.ndarray) -> np.ndarray:
        return self.at(np.asarray(uv[..., 0], float), np.asarray(uv[..., 1], float))

    def at(self, u_px: np.ndarray, v_px: np.ndarray) -> np.ndarray:
        """The signed distance at image points (u, v), -1e3 outside the sampled crop."""
        u = u_px - self.x0
        v = v_px - self.y0
        h, w = self.sdf.shape
        if not u.size:
            return np.zeros(u.shape)
        # the usual case: every point inside the crop, and none needs replacing (nan fails these)
        every = bool(
            u.min() >= 0 and v.min() >= 0 and u.max() <= w - 1.001 and v.max() <= h - 1.001
        )
        if every:
            uc, vc = u, v
        else:
            # false for nan and inf too
            ok = (u >= 0) & (v >= 0) & (u <= w - 1.001) & (v <= h - 1.001)
            uc, vc = np.where(ok, u, 0.0), np.where(ok, v, 0.0)
        fi, fj = np.floor(vc), np.floor(uc)
        idx = fi.astype(np.intp) * w + fj.astype(np.intp)  # flat index of the top-left neighbour
        val = self._bilinear(idx, uc - fj, vc - fi)
        return val if every else np.where(ok, val, -1e3)

    def _bilinear(self, idx: np.ndarray, fu: np.ndarray, fv: np.ndarray) -> np.ndarray:
        """The distance interpolated between the four pixels whose top-left one has flat index
        `idx`, at fractions (fu, fv) along u and v."""
        w = self.sdf.shape[1]
        gu, gv = 1 - fu, 1 - fv
        s = self.sdf.ravel()
        return (
            s.take(idx) * gu * gv
            + s.take(idx + 1) * fu * gv
            + s.take(idx + w) * gu * fv
            + s.take(idx + w + 1) * fu * fv
        )

    def at_uv(self, uv_px: np.ndarray) -> np.ndarray:
        """`at` for points stacked as (M, 2, n) (u and v in axis 1): (M, n), the same numbers in
        fewer array operations (the world fit's disc tests call it hundreds of times a mask)."""
        d = uv_px - self.offset
        every = self._all_in_crop(d)
        h, w = self.sdf.shape
        if not every:
            ok = (d[:, 0] >= 0) & (d[:, 1] >= 0) & (d[:, 0] <= w - 1.001) & (d[:, 1] <= h - 1.001)
            d = np.where(ok[:, None], d, 0.0)
        f = np.floor(d)
        ij = f.astype(np.intp)
        idx = ij[:, 1] * w + ij[:, 0]
        fr = d - f
        val = self._bilinear(idx, fr[:, 0], fr[:, 1])
        return val if every else np.where(ok, val, -1e3)

    def _all_in_crop(self, d: np.ndarray) -> bool:
        """Whether every point of ``d`` (M, 2, n), crop coordinates (u, v in axis 1), lies where
        `at` samples without replacing it (nan fails: it propagates through min and max). One
        reduction per coordinate: the same extremes as one over axes (0, 2), at half the cost."""
        h, w = self.sdf.shape
        # one reduction for both lower limits (nan fails it as it fails each coordinate's)
        return bool(d.min() >= 0 and d[:, 0].max() <= w - 1.001 and d[:, 1].max() <= h - 1.001)

    # How far inside its four corners' range a bilinear sample is certain to fall: the weights sum
    # to one within a few ulps, and the distances are at most thousands of pixels.
    STATE_MARGIN_PX = 1e-6

    def _state(self, thr: float) -> np.ndarray:
        """Per pixel cell (flat index of its top-left corner): 1 if every bilinear sample in it is
        >= thr, -1 if every one is < thr, 0 if that depends on where in the cell it falls."""
        if thr not in self._states:
            q = self.sdf
            a, b, c, d = q[:-1, :-1], q[:-1, 1:], q[1:, :-1], q[1:, 1:]
            lo = np.minimum(np.minimum(a, b), np.minimum(c, d))
            hi = np.maximum(np.maximum(a, b), np.maximum(c, d))
            # compared in float64 (a float64 scalar promotes the float32 corners, as astype did);
            # lo >= thr + margin and hi < thr - margin never hold together (lo <= hi)
            above = lo >= np.float64(thr + self.STATE_MARGIN_PX)
            below = hi < np.float64(thr - self.STATE_MARGIN_PX)
            st = np.zeros(q.shape, np.int8)
            np.subtract(above.view(np.int8), below.view(np.int8), out=st[:-1, :-1])
            self._states[thr] = st.ravel()
        return self._states[thr]

    def all_at_least(
        self,
        uv_px: np.ndarray,
        thr: float,
        valid: np.ndarray | None = None,
        arc: np.ndarray | None = None,
    ) -> np.ndarray:
        """(M,) bool for points stacked (M, 2, n): whether every sample of row m is >= thr, where
        a point outside the sampled crop or not ``valid`` counts as -1e3 and one outside ``arc`` is
        left out. The decision `at_uv(uv).min(axis=-1) >= thr` makes, from a per-cell table of
        where the bilinear sample can fall; only the samples in cells that straddle thr are
        interpolated, with `at_uv`'s arithmetic."""
        d = uv_px - self.offset
        return self.all_at_least_in_crop(d.transpose(1, 0, 2), thr, valid, arc)

    def all_at_least_in_crop(
        self,
        d: np.ndarray,
        thr: float,
        valid: np.ndarray | None = None,
        arc: np.ndarray | None = None,
    ) -> np.ndarray:
        """`all_at_least` for points given in crop coordinates (u, v minus the crop's origin)
        stacked as (2, M, n), u and v each in one block (`DiscBatch` makes them so: the
        reductions and the index then run over contiguous memory). The same decisions."""
        h, w = self.sdf.shape
        mn, mx = np.minimum.reduce, np.maximum.reduce  # ndarray.min and max, without wrappers
        every = bool(
            mn(d, axis=None) >= 0
            and mx(d[0], axis=None) <= w - 1.001
            and mx(d[1], axis=None) <= h - 1.001
        )
        if not every:
            ok = (d[0] >= 0) & (d[1] >= 0) & (d[0] <= w - 1.001) & (d[1] <= h - 1.001)
            d = np.where(ok, d, 0.0)
            valid = ok if valid is None else valid & ok
        # every coordinate is >= 0 here (a point outside the crop was moved to 0): truncation is
        # np.floor, and the cell's corner as a float is np.floor's value
        ij = d.astype(np.intp)
        idx = ij[1] * w + ij[0]
        st = self._state(thr).take(idx)
        if valid is not None:
            st = np.where(valid, st, -1)
        if arc is not None:
            st = np.where(arc, st, 1)
        low = mn(st, axis=-1)
        out = low >= 0
        open_rows = (low == 0).nonzero()[0]  # rows no cell decides: every cell >= 0, some 0
        if len(open_rows):
            sub, cols = np.nonzero(st[open_rows] == 0)
            rows = open_rows[sub]
            fr = d[:, rows, cols] - ij[:, rows, cols]  # (2, K): fu, fv
            g = 1 - fr
            q = self._corners().take(idx[rows, cols], axis=0)  # (K, 4), as _bilinear's 4 takes
            fu, fv, gu, gv = fr[0], fr[1], g[0], g[1]
            val = q[:, 0] * gu * gv + q[:, 1] * fu * gv + q[:, 2] * gu * fv + q[:, 3] * fu * fv
            out[rows[~(val >= thr)]] = False
        return out

    def _corners(self) -> np.ndarray:
        """(cells, 4): per flat index i the four samples `_bilinear` takes for it, s[i], s[i + 1],
        s[i + w], s[i + w + 1] (0 past the table's end, where no sample in the crop looks)."""
        if self._corner_table is None:
            s = self.sdf.ravel()
            n, w = len(s), self.sdf.shape[1]
            pad = np.concatenate([s, np.zeros(w + 1, s.dtype)])
            self._corner_table = np.stack([pad[k : k + n] for k in (0, 1, w, w + 1)], axis=1)
        return self._corner_table


@dataclass(frozen=True)
class WorldFit:
    """A silhouette measured in the world: w x h (cm) and what the fit found."""

    width_cm: float
    height_cm: float
    model: str  # "upright", "round", "lying"
    depth_cm: (
        float  # horizontal distance camera -> object axis (upright/round) or support-plane point
    )
    fit_std_cm: tuple[float, float]  # from the fit's residual and the parts the view hides
    coverage: float  # share of the mask the fitted solid explains (1: all of it)
    details: dict
    base_height_cm: float = math.nan  # the object's lowest point along world up, camera at 0

    def scaled(self, k: float) -> WorldFit:
        """The same fit with the object k times as far (a silhouette fixes shape, not scale)."""
        return WorldFit(
            self.width_cm * k,
            self.height_cm * k,
            self.model,
            self.depth_cm * k,
            (self.fit_std_cm[0] * k, self.fit_std_cm[1] * k),
            self.coverage,
            self.details,
            self.base_height_cm * k,
        )


def _unit(v: np.ndarray) -> np.ndarray:
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


class _Level:
    """A level frame at the camera: e_u world-up, e1 horizontal towards the marker, e2 = e_u x e1."""

    def __init__(self, up_cam: np.ndarray, marker_cam: np.ndarray) -> None:
        self.e_u = _unit(up_cam)
        h = np.asarray(marker_cam, float) - (np.asarray(marker_cam, float) @ self.e_u) * self.e_u
        if np.linalg.norm(h) < 1e-6:
            raise SizingError(
                "the marker is straight below or above the camera: no horizontal direction to it"
            )
        self.e1 = _unit(h)
        self.e2 = np.cross(self.e_u, self.e1)
        self.marker_range_cm = float(np.linalg.norm(h))

    def facing(self, alpha: float) -> tuple[np.ndarray, np.ndarray]:
        """Horizontal unit vectors towards azimuth alpha (e_a) and across it (e_b)."""
        ca, sa = math.cos(alpha), math.sin(alpha)
        return ca * self.e1 + sa * self.e2, ca * self.e2 - sa * self.e1


def _outline_rays(m: np.ndarray, camera: Camera) -> np.ndarray:
    """Unit viewing rays through the outer edge midpoints of the mask's boundary pixels."""

    contours = _contours(m)[0]
    if not contours:
        raise SizingError("mask has no contour")
    px = np.concatenate([c.reshape(-1, 2) for c in contours]).astype(np.float64)
    off = np.array([[0.5, 0.0], [-0.5, 0.0], [0.0, 0.5], [0.0, -0.5]])
    pts = (px[:, None, :] + off[None]).reshape(-1, 2)
    r = camera.rays(pts)
    return r / np.linalg.norm(r, axis=1, keepdims=True)


class _Discs:
    """Horizontal discs centred on a vertical axis, tested for lying inside the silhouette."""

    def __init__(
        self,
        sdf: _SignedDistance,
        camera: Camera,
        lv: _Level,
        alpha: float,
        dist_cm: float,
        tol_px: float,
        n_theta: int = 48,
    ) -> None:
        self.sdf, self.camera, self.lv, self.tol = sdf, camera, lv, tol_px
        self.e_a, self.e_b = lv.facing(alpha)
        self.D = dist_cm
        th = np.linspace(0, 2 * np.pi, n_theta, endpoint=False)
        self.theta = th
        self.ring = np.outer(np.cos(th), self.e_a) + np.outer(np.sin(th), self.e_b)  # (n, 3)

    def points(self, z: np.ndarray, r: np.ndarray) -> np.ndarray:
        z, r = np.broadcast_arrays(np.asarray(z, float), np.asarray(r, float))
        c = self.D * self.e_a + z[..., None] * self.lv.e_u  # (..., 3)
        return c[..., None, :] + r[..., None, None] * self.ring  # (..., n, 3)

    def inside(self, z: np.ndarray, r: np.ndarray, arc: np.ndarray | None = None) -> np.ndarray:
        """Whether each disc lies inside the silhouette (within tol_px); ``arc`` (bool per ring
        point) restricts the test to part of its rim."""
        p = self.points(z, r)
        if arc is not None:
            p = p[..., arc, :]
        shp = p.shape[:-1]
        flat = p.reshape(-1, 3)
        front = flat[:, 2] > 1e-3
        uv = self.camera.project(np.where(front[:, None], flat, [0.0, 0.0, 1.0]))
        s = np.where(front, self.sdf(uv), -1e3).reshape(shp)
        return s.min(axis=-1) >= -self.tol

    def largest(
        self,
        z_of_r,
        r_hi: float,
        arc: np.ndarray | None = None,
        n_scan: int = 24,
        n_bisect: int = 12,
    ) -> float:
        """Largest r in [0, r_hi] whose disc (at height z_of_r(r)) lies inside; 0 if none does."""
        rs = np.linspace(0.0, r_hi, n_scan + 1)
        ok = self.inside(z_of_r(rs), rs, arc)
        if not ok.any():
            return 0.0
        k = int(np.flatnonzero(ok).max())
        if k == n_scan:
            return float(r_hi)
        lo, hi = rs[k], rs[k + 1]
        for _ in range(n_bisect):
            mid = 0.5 * (lo + hi)
            if self.inside(np.array([z_of_r(np.array([mid]))[0]]), np.array([mid]), arc)[0]:
                lo = mid
            else:
                hi = mid
        return float(lo)

    def profile(self, z: np.ndarray, r_hi: float, n_bisect: int = 14) -> np.ndarray:
        """Largest inside radius at each height (discs of one centre are nested, so bisection holds)."""
        z = np.asarray(z, float)
        lo, hi = np.zeros_like(z), np.full_like(z, r_hi)
        ok0 = self.inside(z, lo)
        for _ in range(n_bisect):
            mid = 0.5 * (lo + hi)
            ok = self.inside(z, mid)
            lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
        return np.where(ok0, lo, -1.0)


@dataclass(frozen=True)
class FitQuality:
    """Step counts of `fit_upright`'s searches."""

    widest_bisect: int = 10  # bisection steps of the widest disc per candidate axis
    axis_candidates: int = 13  # axes tried across the silhouette before the golden section
    golden_steps: int = 8  # golden-section steps around the best candidate
    largest_bisect: int = 12  # bisection steps of the top and base discs
    profile_heights: int = 32  # heights of the carved solid whose coverage is measured
    profile_bisect: int = 14  # bisection steps of the radius at each height
    # False: the axis at the middle of the silhouette's azimuth extent, without testing for a
    # one-sided part (a handle) that moves it
    axis_search: bool = True


FULL_QUALITY = FitQuality()
# A cheaper quality for the pitch scan's fits, measured by benchmarks/world_fit_scan.py (as
# sizing.PITCH_SCAN_QUALITY; not the default: see there)
SCAN_QUALITY = FitQuality(profile_bisect=11, largest_bisect=10, golden_steps=6)


def _virtual_y(rays: np.ndarray, lv: _Level, alpha: float) -> np.ndarray:
    """Image y (down, in units of focal length) of rays in a level camera facing azimuth alpha."""
    e_a, _ = lv.facing(alpha)
    return -(rays @ lv.e_u) / (rays @ e_a)


def fit_upright(
    mask: np.ndarray | PreparedMask,
    camera: Camera,
    up_cam,
    marker_cam,
    tol_px: float = 0.6,
    rounded_base: bool = False,
    quality: FitQuality | None = None,
) -> WorldFit:
    """Diameter and height of a solid of revolution about world-up whose projection is the mask.

    Geometry (docs/decisions.md): in a level camera facing the object's vertical axis at horizontal
    distance D, every horizontal disc (height z, radius r) of the solid projects to an ellipse whose
    azimuth half-width is asin(r / D), whatever z is, so the silhouette's azimuth extent gives the
    widest diameter. Its topmost image point is the top disc's back point (the front point when the
    disc is above eye level) and its lowest point the base's front point, so with y = -z / depth,
    z_top = -y_top (D + r_top), z_base = -y_bot (D - r_base). r_top and r_base are the largest discs
    with that top (bottom) point that still fit inside the silhouette. Everything scales with D,
    which is the marker's horizontal range (the axis stands in the vertical plane through the marker
    facing the camera); its unknown offset is the caller's uncertainty.

    With ``rounded_base`` (bowls: `ROUNDED_BASE`) and a lowest outline point that is not a flat
    base's front arc (the rounded wall hides the foot), the hidden bottom is placed inside the cone
    of rays that hides it (`_hidden_bottom`). Cups, bottles and glasses stand on flat
    bases (a chamfer at the base touches the outline less, but hides next to nothing).

    ``quality`` sets the searches' step counts (None: `FULL_QUALITY`, the measurement);
    `SCAN_QUALITY` is a cheaper one for `ArucoSizer.measure_world`'s pitch scan, which only
    compares coverages (benchmarks/world_fit_scan.py: the sizes it leads to against the full
    one's).
    """
    q = quality or FULL_QUALITY
    pm = prepare_mask(mask, camera)
    m, camera = pm.mask, pm.camera
    lv = _Level(np.asarray(up_cam, float), np.asarray(marker_cam, float))
    rays = pm.memo("outline_rays", lambda: _outline_rays(m, camera))
    fwd = rays @ lv.e1
    if np.any(fwd <= 0):
        raise SizingError(
            "the object reaches behind the camera's horizontal (looking straight down?)"
        )
    az = np.arctan2(rays @ lv.e2, fwd)
    a_min, a_max = float(az.min()), float(az.max())
    half = 0.5 * (a_max - a_min)
    sdf = pm.memo("sdf", lambda: _SignedDistance(m, bbox=pm.bbox))

    def discs_at(alpha: float) -> _Discs:
        return _Discs(sdf, camera, lv, alpha, lv.marker_range_cm / math.cos(alpha), tol_px)

    def body(alphas, decided=None, n_z: int = 24):
        """The widest disc of the solid carved to the silhouette about each axis azimuth, as
        `DiscBatch.widest_bounds` brackets (the axis search only compares them: ``decided``)."""
        dist = np.array([lv.marker_range_cm / math.cos(a) for a in alphas])
        zs = np.empty((len(alphas), n_z))
        for i, (a, d) in enumerate(zip(alphas, dist)):
            y = _virtual_y(rays, lv, a)
            zs[i] = np.linspace(-float(y.max()) * d, -float(y.min()) * d, n_z)
        r_hi = np.array([d * math.sin(max(a - a_min, a_max - a)) for a, d in zip(alphas, dist)])
        dsc = DiscBatch(sdf, camera, lv.e_u, lv.e1, lv.e2, np.asarray(alphas, float), dist, tol_px)
        return dsc.widest_bounds(zs, r_hi, q.widest_bisect, decided)

    # the axis: the middle of the azimuth extent, unless a handle or another one-sided part widens
    # the silhouette on one side; then it is where the widest disc fits
    mid = 0.5 * (a_min + a_max)
    alpha = mid
    r_sym = lv.marker_range_cm / math.cos(mid) * math.sin(half)
    if q.axis_search and _widest_below(lambda d: body([mid], d), 0.97 * r_sym):
        cands = mid + half * np.linspace(-0.6, 0.6, q.axis_candidates)
        k = _widest_argmax(lambda d: body(cands, d))
        lo, hi = cands[max(0, k - 1)], cands[min(len(cands) - 1, k + 1)]
        for _ in range(q.golden_steps):  # golden-section search around the best candidate
            a1, a2 = hi - 0.618 * (hi - lo), lo + 0.618 * (hi - lo)
            if _widest_first_at_least_second(lambda d, a1=a1, a2=a2: body([a1, a2], d)):
                hi = a2
            else:
                lo = a1
        alpha = 0.5 * (lo + hi)
    dsc = discs_at(alpha)
    D = dsc.D
    y = _virtual_y(rays, lv, alpha)
    y_top, y_bot = _axis_extent(dsc, float(y.min()), float(y.max()))
    r_hi = D * math.sin(max(alpha - a_min, a_max - alpha))

    def z_top(r):  # disc whose topmost image point is y_top
        return -y_top * (D + np.sign(y_top) * r)

    def z_bot(r):  # disc whose lowest image point is y_bot
        return -y_bot * (D - np.sign(y_bot) * r)

    # Only the far (near) part of the top (base) disc is tested against the outline: its sides are
    # limited by the widest disc anyway, and there a fraction of a pixel of axis error would count.
    # The result is kept within the widest disc that fits across the silhouette.
    back = np.cos(dsc.theta) >= math.cos(math.radians(75.0))
    r_wide = D * math.sin(half) if alpha == mid else r_hi
    one = DiscBatch(sdf, camera, lv.e_u, lv.e1, lv.e2, np.array([alpha]), np.array([D]), tol_px)
    top, bot = one.largest(
        [z_top, z_bot],
        r_hi,
        [back, ~back & (np.cos(dsc.theta) <= -math.cos(math.radians(75.0)))],
        n_bisect=q.largest_bisect,
    )
    r_top, r_base = min(top, r_wide), min(bot, r_wide)
    zt, zb = float(z_top(np.array([r_top]))[0]), float(z_bot(np.array([r_base]))[0])
    contact = _front_contact(dsc, zb, r_base)
    height = zt - zb
    width = D * (math.sin(alpha - a_min) + math.sin(a_max - alpha))
    # the solid between base and top, carved to the silhouette, and how much of the mask it explains
    zs = np.linspace(zb, zt, q.profile_heights) if height > 0 else np.array([zb, zb])
    prof = one.profile(zs[None, :], np.array([r_hi]), q.profile_bisect)[0]
    r_body = float(prof.max()) if len(prof) else 0.0
    coverage = _coverage(m, camera, dsc, zs, np.maximum(prof, 0.0), pm.bbox, pm.n_pixels)
    hidden_std = 0.0
    z_foot = zb
    if rounded_base and (contact < BASE_CONTACT_MIN or height < 0.1 * r_hi):
        # the lowest outline point is where a rounded wall turns away from the view (or the rim's
        # own front), not a flat base: the bottom is hidden below it, inside the cone of rays
        # through that point
        zb = min(zb, zt)
        z_foot, hidden_std = _hidden_bottom(zs, prof, zb, zt, r_base, max(r_body, r_top), D)
        height = zt - z_foot
    px_cm = D / float(np.sqrt(camera.fx * camera.fy))
    perim = max(1.0, len(rays) / 4.0)
    gap_px = (1.0 - coverage) * float(pm.n_pixels) / perim
    s = px_cm * math.hypot(0.5, gap_px)
    return WorldFit(
        width_cm=float(width),
        height_cm=float(height),
        model="upright",
        depth_cm=float(D),
        fit_std_cm=(s, math.hypot(s, hidden_std)),
        coverage=float(coverage),
        details={
            "axis_azimuth_deg": math.degrees(alpha),
            "r_top_cm": r_top,
            "r_base_cm": r_base,
            "r_body_cm": r_body,
            "z_top_cm": zt,
            "z_base_cm": zb,
            "y_top": y_top,
            "y_bot": y_bot,
            "base_contact": contact,
            "z_foot_cm": z_foot,
        },
        base_height_cm=float(z_foot),
    )


# The axis search compares widest discs (`DiscBatch.widest`) without needing their values: each
# comparison below stops the bisection as soon as its brackets settle it, and gives the answer
# the finished bisection's values give (tests/detect/test_world_fit_fast.py; False: every
# bisection runs to the end, the reference).
AXIS_SEARCH_STOPS_EARLY = True


def _ask(bounds, decided):
    return bounds(decided if AXIS_SEARCH_STOPS_EARLY else None)


def _widest_below(bounds, thr: float) -> bool:
    """Whether the one axis's widest disc (-1 if none) is < thr; ``bounds(decided)`` runs
    `DiscBatch.widest_bounds`."""
    got: list[bool] = []

    def decided(lo, hi, fits, active) -> bool:
        if not fits[0]:
            got.append(-1.0 < thr)
        elif hi[0] <= thr:  # the value lies below hi
            got.append(True)
        elif lo[0] >= thr:
            got.append(False)
        return bool(got)

    lo, _, fits = _ask(bounds, decided)
    return got[0] if got else float(lo[0] if fits[0] else -1.0) < thr


def _widest_first_at_least_second(bounds) -> bool:
    """Whether the first of two axes' widest discs is >= the second's (-1 where none fits)."""
    got: list[bool] = []

    def decided(lo, hi, fits, active) -> bool:
        if not fits[0] or not fits[1]:  # -1 against a value >= 0, or against -1
            got.append(bool(fits[0]) or not fits[1])
        elif lo[0] >= hi[1]:
            got.append(True)
        elif hi[0] <= lo[1]:
            got.append(False)
        return bool(got)

    lo, _, fits = _ask(bounds, decided)
    if got:
        return got[0]
    v = np.where(fits, lo, -1.0)
    return bool(v[0] >= v[1])


def _widest_argmax(bounds) -> int:
    """np.argmax of the axes' widest discs (-1 where none fits; the first of equal ones)."""
    got: list[int] = []

    def decided(lo, hi, fits, active) -> bool:
        if not fits.any():
            got.append(0)
            return True
        active &= fits  # -1 loses to any disc that fits
        best = float(lo[active].max())
        active &= ~(hi <= best)  # below another's bracket: not the largest (its own hi > best)
        if int(active.sum()) == 1:
            got.append(int(np.flatnonzero(active)[0]))
        return bool(got)

    active_at_end: list[np.ndarray] = []

    def decided_keep(lo, hi, fits, active) -> bool:
        done = decided(lo, hi, fits, active)
        active_at_end[:] = [active]
        return done

    lo, _, fits = _ask(bounds, decided_keep)
    if got:
        return got[0]
    active = active_at_end[0] if active_at_end else np.ones(len(lo), bool)
    v = np.where(fits & active, lo, -np.inf)
    return int(np.argmax(v))


BOWL_DEPTH_FRACTION = (
    0.4  # depth over rim diameter of a bowl whose wall the view cannot see (0.3-0.45)
)
BASE_CONTACT_MIN = (
    0.8  # flat bases measured 0.92-1.0 on exact silhouettes, rounded bowl walls 0.3-0.64
)


# where a hidden foot lies between the tangent slice (0) and the apex of the cone that hides it (1)
HIDDEN_FOOT_FRACTION = 0.25


def _hidden_bottom(zs, prof, zb: float, zt: float, r_base: float, r_body: float, D: float):
    """Height of a bottom hidden below a tangent slice (zb, r_base), and its 1-sigma uncertainty.

    The lowest outline point is where the ray grazes the wall: below it the wall curves in to the
    foot inside the cone of rays through the slice's front point, which reaches the axis at z_low
    (a foot of radius f can sink at most (r_base - f) / r_base of the way there). The foot is put
    HIDDEN_FOOT_FRACTION of the way from zb to z_low. Bowls differ: on exact parabolic and
    spherical-cap bowls (depth 0.3-0.45 of the diameter, feet 0.3-0.5 of the rim radius, views
    15-50 deg down) the true foot lies a median 0.16 of the way (5-95%: -0.36 to 0.38; the slice
    itself is a little off), heights are unbiased at about 0.19; on the renderer's bowls at about
    0.27. A quarter-ellipse wall fitted to the visible profile, used before, put the foot too deep
    on both (heights +5% on the exact bowls, +0.4 cm on rendered ones): the visible wall does not
    fix the hidden curve's shape, so the fraction is a category prior between the two.
    When the rim hides the whole wall the depth is the category's, within the cone.
    """
    z_low = zb - r_base * abs(zb) / max(1e-6, D - r_base)  # that cone reaches the axis here
    k_max = int(np.argmax(prof))
    n_visible = int(np.sum(prof[: k_max + 1] >= 0))
    if n_visible < 3 or zt - zb < 0.1 * r_body:
        # seen from so high that the rim hides the whole wall: the category's depth, within the cone
        z_est = float(np.clip(zt - BOWL_DEPTH_FRACTION * 2.0 * r_body, z_low, zb))
        return z_est, (zb - z_low) / math.sqrt(12.0)
    z_est = zb + HIDDEN_FOOT_FRACTION * (z_low - zb)
    # uncertainty: a quarter of the range the view leaves open (the model is a category prior)
    return float(z_est), 0.25 * (zb - z_low)


def _front_contact(dsc: _Discs, z: float, r: float, tol_px: float = 1.0) -> float:
    """Share of a disc's front half-circle that lies on the silhouette's outline (within tol_px).

    A flat base seen from above draws the lower outline with its whole front arc; a disc where a
    rounded wall turns away from the view (the bottom of a bowl) touches it only at its front point.
    """
    if r <= 0:
        return 0.0
    p = dsc.points(np.array([z]), np.array([r]))[0]
    n = len(p)
    front = p[n // 4 : 3 * n // 4 + 1]  # theta in [pi/2, 3pi/2]: the half nearer the camera
    s = dsc.sdf(dsc.camera.project(front))
    return float(np.mean(np.abs(s) <= tol_px))


def _axis_extent(dsc: _Discs, y_min: float, y_max: float, n: int = 400) -> tuple[float, float]:
    """Topmost and lowest image y (level camera facing the axis) where the axis line is inside."""
    span = y_max - y_min
    ys = np.linspace(y_min - 0.05 * span, y_max + 0.05 * span, n)
    on_axis = dsc.D * dsc.e_a + (-ys * dsc.D)[:, None] * dsc.lv.e_u  # the discs of radius 0
    s = dsc.sdf(dsc.camera.project(on_axis))
    inside = np.flatnonzero(s >= 0)
    if not len(inside):
        return y_min, y_max
    i, j = int(inside[0]), int(inside[-1])

    def cross(a: int, b: int) -> float:  # linear zero crossing of the sdf between samples a, b
        if a < 0 or a >= n or s[a] == s[b]:
            return float(ys[b])
        return float(ys[a] + (ys[b] - ys[a]) * s[a] / (s[a] - s[b]))

    return cross(i - 1, i), cross(j + 1, j)


def _coverage(
    m: np.ndarray,
    camera: Camera,
    dsc: _Discs,
    zs: np.ndarray,
    rs: np.ndarray,
    bbox: tuple[int, int, int, int] | None = None,
    n_pixels: int | None = None,
) -> float:
    """Share of the mask's pixels inside the projection of the stacked discs (frustum slabs).

    Only the mask's bounding box ``bbox`` (x0, y0, x1, y1) is drawn: nothing outside it counts.
    """
    import cv2

    if len(zs) < 2:
        return 0.0
    pts = dsc.points(zs, rs)  # (K, n, 3)
    if np.any(pts[..., 2] <= 1e-3):
        return 0.0
    uv = camera.project(pts.reshape(-1, 3)).reshape(pts.shape[0], pts.shape[1], 2)
    x0, y0, x1, y1 = bbox if bbox is not None else (0, 0, m.shape[1], m.shape[0])
    # a margin: cv2 clips a polygon at the canvas edge, which moves the edge pixels of its raster
    x0, y0 = max(0, x0 - 4), max(0, y0 - 4)
    x1, y1 = min(m.shape[1], x1 + 4), min(m.shape[0], y1 + 4)
    sub = m[y0:y1, x0:x1]
    # whole pixels of offset in 1/16 px, after rounding: the same raster, shifted
    fixed = np.round(uv * 16).astype(np.int32) - np.array([16 * x0, 16 * y0], np.int32)
    canvas = np.zeros(sub.shape, np.uint8)
    for k in range(len(zs) - 1):
        hull = cv2.convexHull(np.concatenate([fixed[k], fixed[k + 1]]))
        cv2.fillConvexPoly(canvas, hull, 1, lineType=cv2.LINE_8, shift=4)
    total = n_pixels if n_pixels is not None else int(m.sum())
    return float((canvas.astype(bool) & sub).sum()) / float(total)


def fit_round(mask: np.ndarray | PreparedMask, camera: Camera, up_cam, marker_cam) -> WorldFit:
    """Diameter of a ball: its outline's rays form a circular cone of half-angle asin(R / distance).

    The cone's axis and half-angle come from a least-squares fit to the outline rays; the centre
    stands at the marker's horizontal range (as for `fit_upright`), which sets the distance.
    """
    from scipy.optimize import least_squares

    pm = prepare_mask(mask, camera)
    m, camera = pm.mask, pm.camera
    lv = _Level(np.asarray(up_cam, float), np.asarray(marker_cam, float))
    rays = pm.memo("outline_rays", lambda: _outline_rays(m, camera))
    c0 = _unit(camera.rays(pm.centroid_px[None, :])[0])
    g0 = float(np.median(np.arccos(np.clip(rays @ c0, -1, 1))))

    def resid(p):
        c = _unit(np.array([p[0], p[1], 1.0]))
        return np.arccos(np.clip(rays @ c, -1, 1)) - p[2]

    sol = least_squares(
        resid, np.array([c0[0] / c0[2], c0[1] / c0[2], g0]), loss="soft_l1", f_scale=1e-3
    )
    c = _unit(np.array([sol.x[0], sol.x[1], 1.0]))
    gamma = float(sol.x[2])
    ch = c - (c @ lv.e_u) * lv.e_u
    cos_az = float(_unit(ch) @ lv.e1)
    dist = lv.marker_range_cm / max(1e-6, cos_az) / max(1e-6, float(np.linalg.norm(ch)))
    radius = dist * math.sin(gamma)
    res_rad = float(np.sqrt(np.mean(sol.fun**2)))
    px_cm = dist / float(np.sqrt(camera.fx * camera.fy))
    s = 2.0 * math.hypot(0.5 * px_cm, res_rad * dist)
    return WorldFit(
        width_cm=2 * radius,
        height_cm=2 * radius,
        model="round",
        depth_cm=float(dist * np.linalg.norm(ch)),
        fit_std_cm=(s, s),
        coverage=1.0,
        details={"cone_half_angle_deg": math.degrees(gamma), "residual_px": res_rad / px_cm * dist},
        base_height_cm=float(dist * (c @ lv.e_u) - radius),
    )


def fit_lying(
    mask: np.ndarray | PreparedMask,
    camera: Camera,
    up_cam,
    marker_cam,
    plane: str = "horizontal",
    thickness_cm: float = 0.0,
) -> WorldFit:
    """w x h of an object lying on a horizontal support: the mask mapped onto a plane through its
    centre at the marker's horizontal range and measured along its principal axes; w is the extent
    across its long axis, h along it. ``plane`` "horizontal" is the support itself (flat objects:
    cutlery, phones); "vertical" faces the camera (a lying bottle or glass, whose silhouette spans
    its diameter across the view, not its footprint). On the horizontal plane an object
    ``thickness_cm`` thick shows its near side wall too, which lengthens the outline along the
    line of sight by thickness / tan(depression); that is taken off."""
    import cv2

    pm = prepare_mask(mask, camera)
    m, camera = pm.mask, pm.camera
    lv = _Level(np.asarray(up_cam, float), np.asarray(marker_cam, float))
    c = camera.rays(pm.centroid_px[None, :])[0]
    if plane == "horizontal" and -(c @ lv.e_u) <= 1e-3:
        raise SizingError("an object lying on a support must be seen below the horizon")
    ch = c - (c @ lv.e_u) * lv.e_u
    cos_az = float(_unit(ch) @ lv.e1)
    s_ray = lv.marker_range_cm / max(1e-6, cos_az) / float(np.linalg.norm(ch))
    plane_pt = c * s_ray
    if plane == "horizontal":
        R = np.column_stack([lv.e1, lv.e2, lv.e_u])  # x, y horizontal, z (the normal) up
    else:
        f = _unit(ch)  # facing the object's own line of sight: x across it, y up, z to the camera
        R = np.column_stack([-np.cross(lv.e_u, f), lv.e_u, -f])
    rvec = cv2.Rodrigues(R)[0].ravel()
    fake = MarkerPose(
        marker_id=0,
        dictionary="plane",
        side_cm=1.0,
        corners_px=((0, 0),) * 4,
        center_px=(0, 0),
        rvec=tuple(map(float, rvec)),
        tvec_cm=tuple(map(float, plane_pt)),
        reprojection_error_px=0.0,
        tilt_deg=0.0,
    )
    size = measure_mask(m, fake, camera)
    ext = np.array([size.width_cm, size.height_cm])
    if plane == "horizontal" and thickness_cm > 0 and len(size.corners_marker_cm) == 4:
        q = np.asarray(size.corners_marker_cm)[:, :2]
        ax = np.stack([q[1] - q[0], q[3] - q[0]])
        ext = np.linalg.norm(ax, axis=1)
        ax = ax / ext[:, None]
        los = np.array([ch @ lv.e1, ch @ lv.e2]) / float(
            np.linalg.norm(ch)
        )  # line of sight, plane x/y
        cot = float(np.linalg.norm(ch)) / max(1e-6, -(c @ lv.e_u))
        ext = np.maximum(ext - thickness_cm * cot * np.abs(ax @ los), 0.5 * ext)
    a, b = sorted(map(float, ext))
    base = float(plane_pt @ lv.e_u) - (0.0 if plane == "horizontal" else a / 2.0)
    fit = WorldFit(
        width_cm=a,
        height_cm=b,
        model="lying",
        depth_cm=float(np.linalg.norm(ch) * s_ray),
        fit_std_cm=(size.width_std_cm, size.height_std_cm),
        coverage=1.0,
        details={"plane": plane},
        base_height_cm=base,
    )
    # the plane went through the mask's centroid, which perspective pulls towards the camera: put
    # the outline's own centre (that of its extents) at the marker's range instead
    if len(size.corners_marker_cm) == 4:
        centre = plane_pt + R[:, :2] @ np.asarray(size.corners_marker_cm)[:, :2].mean(0)
        k = lv.marker_range_cm / float(centre @ lv.e1) if centre @ lv.e1 > 1e-6 else 1.0
        fit = fit.scaled(k)
    return fit
