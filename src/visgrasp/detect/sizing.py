"""Sizing the target: the bbox method (Eq. 6-9, fronto or marker plane), the mask method
(GrabCut inside the box, the world fit or the marker plane) and the 1-sigma uncertainty of each.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from ..camera import Camera, pixels_at_depth_in_frame, pixels_to_plane_frame, world_up_in_camera
from ..config import ArucoConfig, SizingConfig
from ..errors import ConfigError, MarkerError, SizingError
from ..records import Detection, MarkerPose, ObjectSize, TargetSelection
from . import target as _target
from .marker import MarkerDetector
from .size_prior import SizePrior, load_size_priors
from .world_fit import (
    FLAT_THICKNESS_CM,
    HEIGHT_OVER_WIDTH,
    MIN_MASK_PIXELS,
    ROUNDED_BASE,
    WORLD_SHAPES,
    FitQuality,
    _Level,
    fit_lying,
    fit_round,
    fit_upright,
    measure_mask,
    prepare_mask,
)

# The step counts of the pitch scan's upright fits (`world_fit.FitQuality`; None: the full fit's,
# the default). The pitch the scan finds is refitted at full quality. benchmarks/world_fit_scan.py
# measures the sizes of cheaper scans against the full one's: with the centre's full-quality
# coverage beside cheaper ones, every cheaper scan tried turned world up differently from the full
# one on a scene or two (sizes 1.1-2.9% off); with the centre refitted at the cheaper quality
# (PITCH_SCAN_REFIT_CENTRE) one scene still flipped (2.9%) and the scan tested 4-7% more discs
# than the full one. So the scan stays at full quality.
PITCH_SCAN_QUALITY: FitQuality | None = None
PITCH_SCAN_REFIT_CENTRE = True  # with a cheaper PITCH_SCAN_QUALITY: the centre refitted at it


@dataclass(frozen=True)
class SupportPrior:
    """Where the support the object stands on lies below the marker's centre (cm, positive down):
    ``resting`` (uniform) with probability ``weight`` (the glove rests on or hovers just above that
    table), else ``other`` (uniform: the hand held anywhere above it)."""

    resting: tuple[float, float]
    other: tuple[float, float] | None
    weight: float


def depth_from_support(
    d0_cm: float,
    base_cm: float,
    marker_up_cm: float,
    bound_cm: float,
    support: SupportPrior | None,
    n: int = 401,
    log_size_prior: Callable[[np.ndarray], np.ndarray] | None = None,
) -> tuple[float, float, str | None]:
    """The object's horizontal distance (cm), its 1-sigma and a note (or None), from the marker's
    range ``d0_cm`` (the object within +-``bound_cm`` of it, uniform), the support prior and,
    if given, the object's size prior.

    A silhouette fixes the object up to a scale about the camera: at distance d its lowest point
    is ``base_cm`` * d / d0 along world up (camera at 0), i.e. below(d) = marker_up - base * d / d0
    below the marker's centre, and nothing in the image says which d is right. The support prior
    is a density over that height: a mixture of the resting range (weight w) and the other range
    (1 - w), so the image says how far to trust the resting range only through how much of the
    depth bound each range allows. ``log_size_prior`` (the log density, up to a constant, of the
    sizes the fit implies at the scales d / d0, an array) multiplies that posterior: a depth that
    makes a cup 16 cm wide loses weight. The depth is the one that minimises the expected relative
    error of the area (d^2) under the posterior, its 1-sigma the posterior's (the size prior's
    effect included). Where the resting range does not overlap the bound at all the result is
    that of the other range alone (with a note).
    """
    lo, hi = d0_cm - bound_cm, d0_cm + bound_cm
    cue = support is not None and base_cm < 0
    if bound_cm <= 0 or (not cue and log_size_prior is None):
        return d0_cm, (hi - lo) / math.sqrt(12.0), None
    d = np.linspace(lo, hi, n)
    below = marker_up_cm - base_cm * d / d0_cm

    def density(rng: tuple[float, float] | None) -> np.ndarray:
        if rng is None:
            return np.zeros_like(d)
        a, b = sorted(map(float, rng))
        inside = (below >= a) & (below <= b)
        return inside / max(b - a, 1e-6)

    note = None
    if cue:
        assert support is not None
        rest = density(support.resting)
        p = support.weight * rest + (1.0 - support.weight) * density(support.other)
        s_lo, s_hi = support.resting
        if not rest.any():
            shift = 0.5 * (s_lo + s_hi) - float(np.interp(d0_cm, d, below))
            note = (
                f"the support plane ({s_lo:g}-{s_hi:g} cm below the marker) would put the object "
                f"{shift / abs(base_cm / d0_cm):+.0f} cm off the marker's range, beyond the "
                f"{bound_cm:g} cm bound: the support is ignored"
            )
        if not p.any():  # no support range is consistent with the bound: the bound alone
            if log_size_prior is None:
                return d0_cm, (hi - lo) / math.sqrt(12.0), note
            p = np.ones_like(d)
    else:
        p = np.ones_like(d)
    if log_size_prior is not None:
        lp = np.asarray(log_size_prior(d / d0_cm), float)
        top = float(np.max(lp[p > 0]))
        p = np.where(p > 0, p * np.exp(np.minimum(lp - top, 0.0)), 0.0)
    p = p / p.sum()
    # the d minimising the expected |area / true area - 1| = |d^2 / d_true^2 - 1|: the median of
    # the posterior weighted by 1 / d_true^2
    q = p / (d * d)
    q = q / q.sum()
    c = np.cumsum(q)
    best = float(np.interp(0.5, c - 0.5 * q, d))
    mean = float(p @ d)
    sd = math.sqrt(max(float(p @ (d - mean) ** 2), 0.0))
    return best, max(sd, (hi - lo) / (n - 1)), note


WORLD_POSE_MARGIN = (
    0.004  # unexplained share of the mask by which one IPPE pose must beat the other
)


def _box_mask(bbox_xyxy, camera: Camera) -> np.ndarray:
    """A detector box as a filled silhouette, for the world fits."""
    x0, y0, x1, y1 = (float(v) for v in bbox_xyxy)
    m = np.zeros((camera.height, camera.width), bool)
    m[max(0, int(round(y0))) : int(round(y1)), max(0, int(round(x0))) : int(round(x1))] = True
    return m


# A detector box touches its object on all four sides, so a mask spanning less than this share
# of the box along both axes is GrabCut losing the object (it does on grey frames, whose colour
# models degenerate: the demo bottle became a 21 x 6 px speck), not a measurement.
MIN_MASK_BOX_SPAN = 0.7


def _own_mask(target: Detection) -> np.ndarray:
    """The target's own mask, decoded (callers check first that it has one)."""
    if target.mask is None:
        raise SizingError(f"target '{target.category}' has no mask to measure")
    return target.mask.decode()


def refine_mask_in_box(
    image_bgr: np.ndarray,
    bbox_xyxy,
    iterations: int = 3,
    margin: float = 0.15,
    max_side_px: int | None = 200,
    notes: list[str] | None = None,
    coarse_side_px: int | None = None,
    coarse_iterations: int = 3,
) -> np.ndarray:
    """The object's mask inside a detector box by GrabCut, as an (H, W) bool array.

    GrabCut runs on a crop around the box (the box plus ``margin`` of its size on each side) and
    the largest connected component is kept; if GrabCut finds nothing, or a component spanning
    less than MIN_MASK_BOX_SPAN of the box along both axes, the box itself is returned (and a
    note saying so is appended to ``notes``).
    A crop larger than ``max_side_px`` is segmented at that size and the mask scaled back (GrabCut's
    cost grows with the pixel count; None keeps full resolution).
    With ``coarse_side_px`` GrabCut first runs ``coarse_iterations`` times on the crop at that
    size, and its mask, scaled up, starts ``iterations`` more at ``max_side_px`` (a coarse-to-fine
    mask; measured against the default by benchmarks/pipeline_latency.py's GrabCut table).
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
    small = (
        crop
        if scale == 1.0
        else cv2.resize(crop, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
    )
    rect = (
        int((x0 - cx0) * scale),
        int((y0 - cy0) * scale),
        max(1, int(np.ceil((x1 - x0) * scale))),
        max(1, int(np.ceil((y1 - y0) * scale))),
    )
    gc = np.zeros(small.shape[:2], np.uint8)
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    cv2.setRNGSeed(0)  # GrabCut seeds its colour models by k-means: make the mask repeatable
    coarse = coarse_side_px is not None and max(small.shape[:2]) > coarse_side_px
    if coarse:
        k = coarse_side_px / max(small.shape[:2])
        tiny = cv2.resize(small, None, fx=k, fy=k, interpolation=cv2.INTER_AREA)
        r0 = (
            int(rect[0] * k),
            int(rect[1] * k),
            max(1, int(np.ceil(rect[2] * k))),
            max(1, int(np.ceil(rect[3] * k))),
        )
        g0 = np.zeros(tiny.shape[:2], np.uint8)
        cv2.grabCut(tiny, g0, r0, bgd, fgd, int(coarse_iterations), cv2.GC_INIT_WITH_RECT)
        f0 = ((g0 == cv2.GC_FGD) | (g0 == cv2.GC_PR_FGD)).astype(np.float32)
        f0 = cv2.resize(f0, (small.shape[1], small.shape[0]), interpolation=cv2.INTER_LINEAR)
        gc[:] = cv2.GC_BGD  # outside the box: background, as the rectangle makes it
        x, y, w_r, h_r = rect
        inner = np.where(f0[y : y + h_r, x : x + w_r] >= 0.5, cv2.GC_PR_FGD, cv2.GC_PR_BGD)
        gc[y : y + h_r, x : x + w_r] = inner
        bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
        fg0 = gc == cv2.GC_PR_FGD
        coarse = bool(fg0.any()) and not bool(fg0.all())  # GrabCut needs both kinds of sample
        if coarse:
            cv2.grabCut(small, gc, (0, 0, 1, 1), bgd, fgd, int(iterations), cv2.GC_INIT_WITH_MASK)
        else:  # the coarse mask found nothing (or everything): start from the rectangle
            gc[:] = 0
            cv2.setRNGSeed(0)
    if not coarse:
        cv2.grabCut(small, gc, rect, bgd, fgd, int(iterations), cv2.GC_INIT_WITH_RECT)
    fg = (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
    if scale != 1.0:
        up = cv2.resize(
            fg.astype(np.float32), (crop.shape[1], crop.shape[0]), interpolation=cv2.INTER_LINEAR
        )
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
        notes.append(
            f"segmentation inside the target box failed (GrabCut {why}): the box itself was measured"
        )
    return out


class ArucoSizer(MarkerDetector):
    """Measures the target in cm from the glove's marker (and, for the old single-object use,
    finds the marker and picks the target too: `MarkerDetector` and `detect.target`).

    It is a MarkerDetector because the bbox method's uncertainty re-solves the marker's pose
    from noisy corners.

    >>> from visgrasp.config import ArucoConfig
    >>> sizer = ArucoSizer(ArucoConfig(), Camera.paper_default())
    >>> sizer.config.side_cm
    2.0
    """

    def __init__(
        self,
        config: ArucoConfig | None = None,
        camera: Camera | None = None,
        sizing: SizingConfig | None = None,
    ) -> None:
        super().__init__(config, camera)
        self.sizing = sizing or SizingConfig()
        # read at construction so that a bad file fails here, naming its row
        self.size_priors = (
            load_size_priors(self.sizing.size_prior_file)
            if self.sizing.size_prior == "on"
            else None
        )

    def size_prior_for(self, category: str) -> SizePrior | None:
        """The category's own-size prior when ``sizing.size_prior`` is on (None: no row, or off)."""
        if self.size_priors is None or self.sizing.size_prior_weight <= 0:
            return None
        return self.size_priors.get(category)

    # ------------------------------------------------------------------------------- target
    def selection_distances(self, detections: list[Detection], marker: MarkerPose) -> list[float]:
        """Eq. 4 with the signs made penalties: `detect.target.selection_distances`."""
        return _target.selection_distances(detections, marker, self.config)

    def select_target(self, detections: list[Detection], marker: MarkerPose) -> TargetSelection:
        """Eq. 5: `detect.target.select_target` with this sizer's marker config."""
        return _target.select_target(detections, marker, self.config)

    # ------------------------------------------------------------------------------- size
    def measure(
        self,
        target: Detection,
        marker: MarkerPose,
        mask: np.ndarray | None = None,
        camera: Camera | None = None,
        plane: str | None = None,
        n_samples: int = 48,
        seed: int = 0,
    ) -> ObjectSize:
        """Width and height of the target, cm, with a 1-sigma uncertainty.

        With the mask method (and ``sizing.world_fit_boxes`` for boxes), a category of
        `world_fit.WORLD_SHAPES` and no plane asked for, this is `measure_world`: the object's own
        dimensions. Otherwise the target is measured in a plane: ``plane`` (default: the sizing
        config's) is ``"fronto"`` for the paper's Eq. 6-9 as printed (corners at the marker
        depth, in a plane facing the camera) or ``"marker"`` to intersect the box corners' rays
        with the marker's own plane. With the bbox method the box is a quadrilateral in the plane,
        and each dimension is the shorter of its two opposite edges: for an object lying in a
        tilted plane the bbox touches the object only on its near edge, the far edge of the
        quadrilateral is too long. The uncertainty propagates marker
        corner noise and box-edge noise by Monte Carlo, and adds both IPPE poses when ambiguous.
        """
        cam = camera or self.camera
        explicit_plane = plane or self.sizing.plane
        plane = explicit_plane or ("marker" if self.sizing.method == "mask" else "fronto")
        if plane not in ("marker", "fronto"):
            raise ConfigError(f"plane must be 'marker' or 'fronto', got '{plane}'")
        if self.sizing.world == "on" and explicit_plane is None:  # a plane asked for is measured in
            if target.category in WORLD_SHAPES:
                m = None
                if self.sizing.method == "mask" and (mask is not None or target.mask is not None):
                    m = mask if mask is not None else _own_mask(target)
                elif self.sizing.world_fit_boxes:
                    m = _box_mask(target.bbox_xyxy, cam)
                if m is not None:
                    return self.measure_world(m, target.category, marker, cam)
        if self.sizing.method == "mask" and (mask is not None or target.mask is not None):
            m = mask if mask is not None else _own_mask(target)
            if plane == "fronto":  # the plane z = d_z facing the camera, as a pose: Eq. 6-7 exactly
                marker = marker.model_copy(update={"rvec": (math.pi, 0.0, 0.0), "ambiguous": False})
            size = measure_mask(m, marker, cam, category=target.category)
            # the marker's scale is known to about corner noise / side length (4 corners averaged)
            c = np.asarray(marker.corners_px, float)
            side_px = float(np.mean(np.linalg.norm(c - np.roll(c, 1, axis=0), axis=1)))
            rel = math.hypot(
                self.config.corner_noise_px / (side_px * math.sqrt(2.0)),
                self.sizing.mask_model_rel_std,
            )
            w_std = math.hypot(size.width_std_cm, rel * size.width_cm)
            h_std = math.hypot(size.height_std_cm, rel * size.height_cm)
            if marker.ambiguous and marker.alternative_rvec is not None:
                alt = marker.model_copy(
                    update={"rvec": marker.alternative_rvec, "tvec_cm": marker.alternative_tvec_cm}
                )
                try:
                    other = measure_mask(m, alt, cam, category=target.category)
                    w_std = math.hypot(w_std, (other.width_cm - size.width_cm) / 2.0)
                    h_std = math.hypot(h_std, (other.height_cm - size.height_cm) / 2.0)
                except SizingError:
                    pass
            return size.model_copy(update={"width_std_cm": w_std, "height_std_cm": h_std})
        x0, y0, x1, y1 = target.bbox_xyxy
        if x1 - x0 < 1 or y1 - y0 < 1:
            raise SizingError(f"target box {target.bbox_xyxy} is smaller than one pixel")
        box = np.array([[x0, y1], [x1, y1], [x1, y0], [x0, y0]], dtype=np.float64)  # e, f, g, h
        rvec = np.asarray(marker.rvec, float)
        tvec = np.asarray(marker.tvec_cm, float)
        w, h, corners_m = self._box_size(box, rvec, tvec, cam, plane)

        rmat = cv2.Rodrigues(rvec)[0]
        rng = np.random.default_rng(seed)
        corners_px = np.asarray(marker.corners_px, float)
        samples = []
        for _ in range(n_samples):
            noisy_c = corners_px + rng.normal(0.0, self.config.corner_noise_px, corners_px.shape)
            noisy_b = box + rng.normal(0.0, self.sizing.box_noise_px, box.shape)
            try:
                cand = self._solve(noisy_c, cam)
            except MarkerError:
                continue
            # keep the sample on the same branch of the ambiguity as the chosen pose
            pick = min(cand, key=lambda p: np.linalg.norm(cv2.Rodrigues(p.rvec)[0] - rmat))
            try:
                sw, sh, _ = self._box_size(noisy_b, pick.rvec, pick.tvec, cam, plane)
            except SizingError:
                continue
            samples.append((sw, sh))
        sd = np.std(np.asarray(samples), axis=0) if len(samples) >= 2 else np.array([0.0, 0.0])
        w_std, h_std = float(sd[0]), float(sd[1])
        if marker.ambiguous and marker.alternative_rvec is not None:
            try:
                aw, ah, _ = self._box_size(
                    box,
                    np.asarray(marker.alternative_rvec, float),
                    np.asarray(marker.alternative_tvec_cm, float),
                    cam,
                    plane,
                )
                w_std = math.hypot(w_std, (aw - w) / 2.0)
                h_std = math.hypot(h_std, (ah - h) / 2.0)
            except SizingError:
                pass
        return ObjectSize(
            width_cm=w,
            height_cm=h,
            width_std_cm=w_std,
            height_std_cm=h_std,
            method="bbox",
            depth_cm=float(tvec[2]),
            corners_marker_cm=[tuple(map(float, p)) for p in corners_m],
        )

    def measure_world(
        self, mask: np.ndarray, category: str, marker: MarkerPose, camera: Camera | None = None
    ) -> ObjectSize:
        """The object's own w x h (cm) from its mask, the world's up and the marker (docs/decisions.md).

        Upright categories are fitted as solids of revolution about world up (a silhouette no
        upright solid explains falls back to the lying path, with a note), balls as spheres, flat
        ones in a horizontal support plane; the object stands at the marker's horizontal range.
        The 1-sigma uncertainty combines the fit's residual and hidden parts, the depth bound
        (uniform +-sizing.object_depth_bound_cm), the marker's scale, the world-up source (the
        config's pitch without an IMU: refitted at +-no_imu_pitch_std_deg) and both IPPE poses
        when ambiguous.
        """
        cam = camera or self.camera
        sz = self.sizing
        shape = WORLD_SHAPES[category]
        prior = self.size_prior_for(category)
        notes: list[str] = []
        prepared = prepare_mask(mask, cam)  # checked once; outline and signed distance are shared
        fits: dict[tuple, object] = {}

        def fit(up, t, quality=None):
            # the same world up and marker give the same fit: the pose choice and the uncertainty
            # ask for some twice
            key = (
                tuple(np.asarray(up, float).tolist()),
                tuple(np.asarray(t, float).tolist()),
                quality,
            )
            if key not in fits:
                fits[key] = fit_once(up, t, quality)
            return fits[key]

        def fit_once(up, t, quality=None):
            if shape == "round":
                return fit_round(prepared, cam, up, t)
            if shape == "lying":
                return fit_lying(
                    prepared,
                    cam,
                    up,
                    t,
                    plane="horizontal",
                    thickness_cm=FLAT_THICKNESS_CM.get(category, 0.0),
                )
            f = fit_upright(
                prepared, cam, up, t, rounded_base=category in ROUNDED_BASE, quality=quality
            )
            if f.coverage >= sz.upright_min_coverage and f.height_cm > 0:
                return f
            # a rough mask (GrabCut, a handle, a shadow) also leaves some of itself unexplained;
            # a lying solid leaves the widest upright disc far narrower than the silhouette is wide
            if f.height_cm > 0 and f.details["r_body_cm"] >= 0.7 * f.width_cm / 2:
                return f
            return fit_lying(prepared, cam, up, t, plane="vertical")

        up = np.asarray(
            marker.world_up_cam
            if marker.world_up_cam is not None
            else world_up_in_camera(self.config.camera_pitch_down_deg),
            float,
        )
        up = up / np.linalg.norm(up)
        t = np.asarray(marker.tvec_cm, float)

        def placed(up_v, t_v):
            """The fit at the depth both bounds allow: (fit, 1-sigma of the depth, note or None)."""
            f0 = fit(up_v, t_v)
            d0 = f0.depth_cm
            support = None
            if sz.support_below_marker_cm is not None and f0.base_height_cm < -1e-3:
                support = SupportPrior(
                    sz.support_below_marker_cm, sz.support_other_below_marker_cm, sz.support_weight
                )
            log_prior = None
            if prior is not None and f0.model == shape:  # a fallback's w x h mean other things
                w0, h0, k = f0.width_cm, f0.height_cm, sz.size_prior_weight

                def log_prior(scale: np.ndarray) -> np.ndarray:
                    return k * prior.log_density(scale, w0, h0)

            d, sd, note = depth_from_support(
                d0,
                f0.base_height_cm,
                float(t_v @ up_v),
                sz.object_depth_bound_cm,
                support,
                log_size_prior=log_prior,
            )
            return f0.scaled(d / d0), sd, note

        res, depth_sd, note = placed(up, t)
        ambiguous = marker.ambiguous and marker.alternative_tvec_cm is not None
        up_alt = np.asarray(
            marker.alternative_world_up_cam if marker.alternative_world_up_cam is not None else up,
            float,
        )
        t_alt = (
            np.asarray(marker.alternative_tvec_cm, float)
            if marker.alternative_tvec_cm is not None
            else t
        )
        if ambiguous and res.model == "upright":
            # the scene's consistency: under the wrong pose world up is off, and no solid standing
            # upright explains the silhouette as well (measured: 0.995-1.0 of the mask explained
            # under the true pose, 0.69-0.99 under the other on rendered scenes)
            try:
                other, o_sd, o_note = placed(up_alt, t_alt)
            except SizingError:
                other = None
            if other is not None and other.model == "upright":
                miss, o_miss = 1.0 - res.coverage, 1.0 - other.coverage
                if max(miss, o_miss) - min(miss, o_miss) > WORLD_POSE_MARGIN and max(
                    miss, o_miss
                ) > 2 * min(miss, o_miss):
                    if o_miss < miss:
                        res, depth_sd, note, up, t = other, o_sd, o_note, up_alt, t_alt
                        notes.append(
                            "the other IPPE pose explains the silhouette as an upright solid better: sized with it"
                        )
                    ambiguous = False
        if (
            res.model == "upright"
            and marker.world_up_source == "imu"
            and self.config.refine_below_tilt_deg > 0
            and marker.tilt_deg < self.config.refine_below_tilt_deg
        ):
            # a marker seen nearly face-on leaves the glasses' pitch uncertain by degrees; the
            # upright solid's silhouette fixes it (the misfit grows ~0.5-1% of the mask per degree)
            axis = _Level(up, t).e2
            deltas = np.arange(-10.0, 10.01, 2.5)
            centre = len(deltas) // 2
            misfit = [math.inf] * len(deltas)  # inf: not fitted
            misfit[centre] = 1.0 - res.coverage
            # the scan's fits only rank coverages: they may run cheaper searches
            # (PITCH_SCAN_QUALITY), the centre refitted with them so that every coverage compared
            # has the same bias (PITCH_SCAN_REFIT_CENTRE)
            quality = PITCH_SCAN_QUALITY

            def scan(i: int) -> float:
                u2 = cv2.Rodrigues(axis * math.radians(float(deltas[i])))[0] @ up
                try:
                    return 1.0 - fit(u2, t, quality).coverage
                except SizingError:
                    return 1.0

            if misfit[centre] > WORLD_POSE_MARGIN:  # else no pitch can beat it by the margin
                if quality is not None and PITCH_SCAN_REFIT_CENTRE:
                    misfit[centre] = scan(centre)
                # downhill from the centre on either side, stopping where the misfit rises: the
                # scan's minimum whenever the misfit has one valley per side (each fit is costly)
                for step in (-1, 1):
                    i = centre + step
                    misfit[i] = scan(i)
                    while 0 < i < len(deltas) - 1 and misfit[i] < misfit[i - step]:
                        i += step
                        misfit[i] = scan(i)
            k = int(np.argmin(misfit))
            # a minimum on the edge of the scan is no minimum: the silhouette is not telling
            if 0 < k < len(deltas) - 1 and misfit[k] < misfit[len(deltas) // 2] - WORLD_POSE_MARGIN:
                dlt = float(deltas[k])
                if 0 < k < len(deltas) - 1:  # the parabola through the three best
                    a, b, c = misfit[k - 1], misfit[k], misfit[k + 1]
                    den = a - 2 * b + c
                    if den > 1e-12:
                        dlt += 2.5 * 0.5 * (a - c) / den
                u2 = cv2.Rodrigues(axis * math.radians(dlt))[0] @ up
                r2 = placed(u2, t)
                if r2[0].model == "upright":
                    up, (res, depth_sd, note) = u2, r2
                    notes.append(
                        f"world up turned {dlt:+.1f} deg in pitch to fit the upright silhouette "
                        "(marker seen nearly face-on)"
                    )
        if note:
            notes.append(note)
        if res.model == "upright" and res.coverage < sz.upright_min_coverage:
            notes.append(
                f"the upright fit explains only {res.coverage:.0%} of the {category}'s mask (a rough mask?)"
            )
        if shape == "upright" and res.model == "lying":
            notes.append(
                f"the {category}'s silhouette fits no upright solid (lying?): measured in a "
                "vertical plane at the marker's range"
            )
        w, h = res.width_cm, res.height_cm
        var_w, var_h = res.fit_std_cm[0] ** 2, res.fit_std_cm[1] ** 2
        if prepared.bbox[1] <= 0 and res.model == "upright":
            # the frame cuts the object's top off: the fitted height is only a lower bound
            note = (
                f"the {category}'s top is outside the frame: its height is at least "
                f"{res.height_cm:.1f} cm"
            )
            ratio = HEIGHT_OVER_WIDTH.get(category)
            if ratio is not None:
                lo_h, hi_h = max(h, ratio[0] * w), max(h, ratio[1] * w)
                h, var_h = 0.5 * (lo_h + hi_h), var_h + (hi_h - lo_h) ** 2 / 12.0
                note += f", taken as {h:.1f} cm from a {category}'s proportions"
            notes.append(note)
        # scale: the depth bounds, the marker's own scale, the model error
        corners = np.asarray(marker.corners_px, float)
        side_px = float(np.mean(np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1)))
        rel = math.sqrt(
            (depth_sd / max(res.depth_cm, 1e-6)) ** 2
            + (self.config.corner_noise_px / (side_px * math.sqrt(2.0))) ** 2
            + sz.world_model_rel_std**2
        )
        var_w += (rel * w) ** 2
        var_h += (rel * h) ** 2
        if marker.world_up_source == "config" and sz.no_imu_pitch_std_deg > 0:
            notes.append(
                "world up from the configured glasses pitch (no IMU): size uncertainty widened"
            )
            for sgn in (-1.0, 1.0):
                rx = cv2.Rodrigues(
                    np.array([sgn * math.radians(sz.no_imu_pitch_std_deg), 0.0, 0.0])
                )[0]
                try:
                    o = placed(rx @ up, t)[0]
                except SizingError:
                    continue
                var_w += 0.5 * (o.width_cm - w) ** 2
                var_h += 0.5 * (o.height_cm - h) ** 2
        if ambiguous:
            try:
                o = placed(up_alt, t_alt)[0]
                var_w += ((o.width_cm - w) / 2.0) ** 2
                var_h += ((o.height_cm - h) / 2.0) ** 2
            except SizingError:
                pass
        return ObjectSize(
            width_cm=float(w),
            height_cm=float(h),
            width_std_cm=math.sqrt(var_w),
            height_std_cm=math.sqrt(var_h),
            method="mask",
            depth_cm=float(res.depth_cm),
            model=res.model,
            notes=notes,
            world_up_cam=tuple(map(float, up)),
        )

    def _box_size(self, box: np.ndarray, rvec, tvec, cam: Camera, plane: str):
        try:
            pts = (pixels_to_plane_frame if plane == "marker" else pixels_at_depth_in_frame)(
                box, rvec, tvec, cam
            )
        except Exception as exc:  # ray parallel to the plane, or a point behind the camera
            raise SizingError(f"cannot map the target box into the marker plane: {exc}") from None
        if plane == "marker":
            depth = (pts @ cv2.Rodrigues(rvec)[0].T + tvec)[:, 2]
            if np.any(depth <= 0):
                raise SizingError(
                    "target box maps behind the camera in the marker plane (marker pose wrong?)"
                )
        e, f, g, hh = pts
        if plane == "fronto":  # paper: width |e - f|, height |f - g|
            w, h = float(np.linalg.norm(e - f)), float(np.linalg.norm(f - g))
        else:
            w = float(min(np.linalg.norm(e - f), np.linalg.norm(hh - g)))
            h = float(min(np.linalg.norm(f - g), np.linalg.norm(e - hh)))
        if not (w > 0 and h > 0 and math.isfinite(w) and math.isfinite(h)):
            raise SizingError(f"degenerate target size {w} x {h} cm")
        return w, h, pts


def segment_target(
    image_bgr: np.ndarray,
    target: Detection,
    sizing: SizingConfig,
    colourless: bool,
    notes: list[str],
) -> np.ndarray | None:
    """The mask the size stage measures when the target has none of its own: GrabCut inside the
    box for the mask method (``sizing.segmentation``); None: the target's own mask or box."""
    if sizing.method != "mask" or target.mask is not None or sizing.segmentation == "off":
        return None
    if colourless:
        # GrabCut separates by colour: on a grey frame its models degenerate and a sliver can
        # still span the box one way (the demo bottle: 2.9 x 21.1 cm, fitted as lying). Measure
        # the box itself, as the sizing config says.
        notes.append(
            "colourless frame: no segmentation inside the target box, the box itself was measured"
        )
        return None
    return refine_mask_in_box(
        image_bgr,
        target.bbox_xyxy,
        iterations=sizing.grabcut_iterations,
        notes=notes,
        coarse_side_px=sizing.grabcut_coarse_side_px,
        coarse_iterations=sizing.grabcut_coarse_iterations,
    )


def size_warnings(size: ObjectSize, sizing: SizingConfig) -> list[str]:
    """The size's own notes, and a warning when its 1-sigma is over ``sizing.high_uncertainty_rel``
    of either dimension."""
    out = list(size.notes)
    rel = max(size.width_std_cm / size.width_cm, size.height_std_cm / size.height_cm)
    if rel > sizing.high_uncertainty_rel:
        out.append(f"size uncertainty is high ({rel:.0%} of the size)")
    return out
