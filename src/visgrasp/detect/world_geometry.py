"""Shared work of the world fit (detect/world_fit.py): a mask prepared once for all its fits, and
horizontal discs about several candidate axes tested against the silhouette in one batch.

Both give the numbers the one-at-a-time code gives (the same floating-point operations per point).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from ..camera import Camera


def mask_box(mask: np.ndarray) -> tuple[int, int, int, int]:
    """The box (x0, y0, x1, y1), end exclusive, of a non-empty 2-D bool mask's pixels (one pass of
    cv2 over the frame instead of numpy's row and column reductions)."""
    import cv2

    m = np.ascontiguousarray(mask)
    x, y, w, h = cv2.boundingRect(m.view(np.uint8) if m.dtype == bool else m.astype(np.uint8))
    return (int(x), int(y), int(x + w), int(y + h))


class PreparedMask:
    """A checked boolean mask, the camera at its resolution, and what fits of it share.

    `measure_world` fits one mask up to a dozen times (depth bounds, both marker poses, a pitch
    scan); its signed distance, outline rays and pixel count do not change between those fits, so
    each is made once, on first use, through `memo`.
    """

    def __init__(self, mask: np.ndarray, camera: Camera, source_camera: Camera) -> None:
        self.mask = mask
        self.camera = camera  # scaled to the mask's size
        self.source_camera = source_camera  # the camera the caller gave
        # the mask's box (x0, y0, x1, y1), end exclusive: work restricted to it counts the same
        self.bbox = mask_box(mask)
        x0, y0, x1, y1 = self.bbox
        sub = mask[y0:y1, x0:x1]
        # the pixels' mean position from their counts per column and per row: the sums are exact
        # integers, as np.mean's of the pixels' coordinates are (below 2**53), and each is divided
        # by the count once, so the centroid is the mean's to the last bit
        per_col = np.count_nonzero(sub, axis=0)
        per_row = np.count_nonzero(sub, axis=1)
        n = int(per_col.sum())
        self.n_pixels = n
        sx = int(per_col @ np.arange(x0, x1, dtype=np.int64))
        sy = int(per_row @ np.arange(y0, y1, dtype=np.int64))
        self.centroid_px = np.array([sx / n, sy / n]) if n else np.array([np.nan, np.nan])
        self._memo: dict[Any, Any] = {}

    def memo(self, key: Any, make: Callable[[], Any]) -> Any:
        if key not in self._memo:
            self._memo[key] = make()
        return self._memo[key]


# the reductions of the disc tests' hot path, called without ndarray.min's and max's wrappers
_MIN, _MAX = np.minimum.reduce, np.maximum.reduce

# cos and sin of the ring's angles, per number of ring points (the same for every batch)
_RING_TRIG: dict[int, tuple[np.ndarray, np.ndarray]] = {}


class DiscBatch:
    """Horizontal discs about A vertical axes at once (one `_Discs` per azimuth, batched).

    Axis a stands at azimuth alphas[a], horizontal distance dist_cm[a]; heights and radii are
    (A, K) arrays. The arithmetic per point is `_Discs`'s, so profiles come out identical.
    """

    CHUNK = 96  # discs per block of work
    # False: every disc test takes `_inside_at_reference` (the tests compare the two paths)
    use_stacked = True
    LOOKAHEAD = 4  # bisection steps of `largest` tested in one batch (1: one at a time)

    def __init__(
        self,
        sdf,
        camera: Camera,
        e_u: np.ndarray,
        e1: np.ndarray,
        e2: np.ndarray,
        alphas: np.ndarray,
        dist_cm: np.ndarray,
        tol_px: float,
        n_theta: int = 48,
    ) -> None:
        self.sdf, self.camera, self.tol, self.e_u = sdf, camera, tol_px, e_u
        alphas = np.asarray(alphas, float)
        # per axis, exactly as _Level.facing does it (math's cos/sin times vectors)
        ca = np.array([math.cos(a) for a in alphas.tolist()])[:, None]
        sa = np.array([math.sin(a) for a in alphas.tolist()])[:, None]
        e_a, e_b = ca * e1 + sa * e2, ca * e2 - sa * e1
        self.e_a, self.D = e_a, np.asarray(dist_cm, float)
        if n_theta not in _RING_TRIG:
            th = np.linspace(0, 2 * np.pi, n_theta, endpoint=False)
            _RING_TRIG[n_theta] = (np.cos(th)[None, :, None], np.sin(th)[None, :, None])
        cos_t, sin_t = _RING_TRIG[n_theta]
        self.ring = cos_t * e_a[:, None, :] + sin_t * e_b[:, None, :]  # (A, n, 3)
        self._ring_c: list[np.ndarray] | None = None  # (A, n) per coordinate, made on first use
        self.ring_t = np.ascontiguousarray(self.ring.transpose(2, 0, 1))  # (3, A, n)
        self.base = self.D[:, None] * e_a  # the axes' foot points at eye level (A, 3)
        k = camera.K
        # the stacked path (`_inside_at_stacked`) needs a pinhole camera without skew; it gives
        # `_inside_at_reference`'s numbers (tests/detect/test_world_fit_fast.py)
        self.stacked = (
            self.use_stacked
            and not np.any(camera.dist)
            and k[0, 1] == 0.0
            and hasattr(sdf, "all_at_least_in_crop")
        )
        self._k_scale = np.array([[[k[0, 0]]], [[k[1, 1]]]])  # (2, 1, 1)
        self._k_centre = np.array([[[k[0, 2]]], [[k[1, 2]]]])

    def inside(self, z: np.ndarray, r: np.ndarray) -> np.ndarray:
        """(A, K) bool: whether each disc lies inside the silhouette (within tol_px)."""
        a = np.broadcast_to(np.arange(len(self.D))[:, None], z.shape)
        ok = self.inside_at(a.ravel(), z.ravel(), np.broadcast_to(r, z.shape).ravel())
        return ok.reshape(z.shape)

    def inside_at(
        self, axis: np.ndarray, z: np.ndarray, r: np.ndarray, arc: np.ndarray | None = None
    ) -> np.ndarray:
        """(M,) bool: whether disc m, about axis[m] at height z[m] with radius r[m], lies inside;
        ``arc`` (M, n_theta) bool restricts each disc's test to part of its rim."""
        if len(axis) > self.CHUNK:  # in blocks that stay in cache: the same numbers, faster
            c = self.CHUNK
            return np.concatenate(
                [
                    self.inside_at(
                        axis[i : i + c],
                        z[i : i + c],
                        r[i : i + c],
                        None if arc is None else arc[i : i + c],
                    )
                    for i in range(0, len(axis), c)
                ]
            )
        if self.stacked:
            return self._inside_at_stacked(axis, z, r, arc)
        return self._inside_at_reference(axis, z, r, arc)

    def _inside_at_stacked(
        self, axis: np.ndarray, z: np.ndarray, r: np.ndarray, arc: np.ndarray | None
    ) -> np.ndarray:
        """`_inside_at_reference` with the three coordinates (and u, v) stacked in one array:
        the same operations per point, a third of the array calls."""
        one = len(self.D) == 1
        base = self.base if one else self.base[axis]  # (M, 3)
        ring = self.ring_t if one else self.ring_t[:, axis]  # (3, 1 | M, n)
        c = base.T + self.e_u[:, None] * z  # (3, M)
        p = c[:, :, None] + r[:, None] * ring  # (3, M, n)
        zc = p[2]
        every = bool(_MIN(zc, axis=None) > 1e-3)  # nan fails it, as it fails zc > 1e-3
        if every:
            d = p[:2] / zc
            front = None
        else:  # as Camera.project of a point moved to (0, 0, 1); those count as outside
            front = zc > 1e-3
            d = np.where(front, p[:2], 0.0) / np.where(front, zc, 1.0)
        d *= self._k_scale  # no skew: k01 * y adds zero
        d += self._k_centre
        d -= self.sdf.offset[:, :, None]  # crop coordinates, as `all_at_least` makes them
        return self.sdf.all_at_least_in_crop(d, -self.tol, front, arc)

    def _inside_at_reference(
        self, axis: np.ndarray, z: np.ndarray, r: np.ndarray, arc: np.ndarray | None
    ) -> np.ndarray:
        one = len(self.D) == 1  # a single axis: broadcast instead of gathering
        base = self.base if one else self.base[axis]  # (M, 3)
        if self._ring_c is None:
            self._ring_c = [np.ascontiguousarray(self.ring[:, :, i]) for i in range(3)]
        ring_c = self._ring_c
        xyz = []
        for i in range(3):  # per coordinate: centre + r * ring, as _Discs.points does it
            c = base[:, i] + z * self.e_u[i]  # (M,)
            ring = ring_c[i] if one else ring_c[i][axis]
            xyz.append(c[:, None] + r[:, None] * ring)  # (M, n)
        x, y, zc = xyz
        front = zc > 1e-3
        k = self.camera.K
        every = bool(front.all())
        if not every:  # as Camera.project of a point moved to (0, 0, 1); those count as outside
            x, y, zc = np.where(front, x, 0.0), np.where(front, y, 0.0), np.where(front, zc, 1.0)
        if np.any(self.camera.dist):
            uv = self.camera.project(np.stack([x, y, zc], axis=-1))
            u, v = uv[:, 0].reshape(x.shape), uv[:, 1].reshape(x.shape)
        else:  # Camera.project's pinhole arithmetic, without stacking the points
            xn, yn = x / zc, y / zc
            u, v = k[0, 0] * xn + k[0, 1] * yn + k[0, 2], k[1, 1] * yn + k[1, 2]
        s = self.sdf.at(u, v)
        if not every:
            s = np.where(front, s, -1e3)
        if arc is not None:
            s = np.where(arc, s, np.inf)
        return s.min(axis=-1) >= -self.tol

    def largest(
        self, z_of_r: list, r_hi: float, arcs: list, n_scan: int = 24, n_bisect: int = 12
    ) -> list[float]:
        """`_Discs.largest` for several problems about axis 0 at once: for each i, the largest r
        in [0, r_hi] whose disc at height z_of_r[i](r) lies inside over arcs[i]; 0 if none does."""
        n_p, n_th = len(z_of_r), self.ring.shape[1]
        arc_rows = [np.ones(n_th, bool) if a is None else np.asarray(a, bool) for a in arcs]
        rs = np.linspace(0.0, r_hi, n_scan + 1)
        ok = self.inside_at(
            np.zeros(n_p * len(rs), np.intp),
            np.concatenate([f(rs) for f in z_of_r]),
            np.tile(rs, n_p),
            np.repeat(np.stack(arc_rows), len(rs), axis=0),
        )
        ok = ok.reshape(n_p, len(rs))
        out = [0.0] * n_p
        lo, hi, active = {}, {}, []
        for i in range(n_p):
            if not ok[i].any():
                continue
            k = int(np.flatnonzero(ok[i]).max())
            if k == n_scan:
                out[i] = float(r_hi)
                continue
            lo[i], hi[i] = rs[k], rs[k + 1]
            active.append(i)
        if not active:
            return out
        arc_act = np.stack([arc_rows[i] for i in active])
        lo_a = np.array([lo[i] for i in active])
        hi_a = np.array([hi[i] for i in active])
        n_a, rows = len(active), np.arange(len(active))
        steps = n_bisect
        while steps > 0:
            # the next `depth` steps of every bisection at once: the midpoints of every branch
            # they can take (a tree in level order: node q's children are 2q+1 on a miss, 2q+2 on
            # a fit), tested in one batch, then the path the tests choose is followed. Each
            # midpoint is the one the step-by-step bisection computes on that path.
            depth = min(self.LOOKAHEAD, steps)
            n_nodes = 2**depth - 1
            n_mid = np.empty((n_a, n_nodes))
            # level by level: the level's nodes q0 .. 2 q0 have brackets (b_lo, b_hi), their
            # children 2q+1 (a miss: (lo, mid)) and 2q+2 (a fit: (mid, hi)) follow in that order
            b_lo, b_hi = lo_a[:, None], hi_a[:, None]
            for level in range(depth):
                q0 = 2**level - 1
                m = 0.5 * (b_lo + b_hi)
                n_mid[:, q0 : 2 * q0 + 1] = m
                if level + 1 < depth:
                    b_lo = np.stack([b_lo, m], axis=2).reshape(n_a, -1)
                    b_hi = np.stack([m, b_hi], axis=2).reshape(n_a, -1)
            zs = np.concatenate([z_of_r[i](n_mid[j]) for j, i in enumerate(active)])
            good = self.inside_at(
                np.zeros(n_a * n_nodes, np.intp),
                zs,
                n_mid.ravel(),
                np.repeat(arc_act, n_nodes, axis=0),
            ).reshape(n_a, n_nodes)
            q_at = np.zeros(n_a, np.intp)
            for _ in range(depth):
                g, m = good[rows, q_at], n_mid[rows, q_at]
                lo_a, hi_a = np.where(g, m, lo_a), np.where(g, hi_a, m)
                q_at = 2 * q_at + 1 + g
            steps -= depth
        for j, i in enumerate(active):
            out[i] = float(lo_a[j])
        return out

    def profile(self, z: np.ndarray, r_hi: np.ndarray, n_bisect: int = 14) -> np.ndarray:
        """(A, K) largest inside radius at each height of each axis (-1 where none fits)."""
        z = np.asarray(z, float)
        shape = z.shape
        axis = np.broadcast_to(np.arange(len(self.D))[:, None], shape).ravel()
        zf = z.ravel()
        lo = np.zeros(zf.shape)
        hi = np.broadcast_to(np.asarray(r_hi, float)[:, None], shape).ravel().copy()
        ok0 = self.inside_at(axis, zf, lo)
        for _ in range(n_bisect):
            mid = 0.5 * (lo + hi)
            ok = self.inside_at(axis, zf, mid)
            lo, hi = np.where(ok, mid, lo), np.where(ok, hi, mid)
        return np.where(ok0, lo, -1.0).reshape(shape)

    def widest(self, z: np.ndarray, r_hi: np.ndarray, n_bisect: int = 14) -> np.ndarray:
        """(A,) the largest radius of `profile` over each axis's heights (-1 where none fits).

        One bisection per axis over the heights where the last accepted radius fitted: discs of
        one centre are nested, so a height that fails at a radius stays out of the running; the
        answer is the profile's maximum, at a fraction of its discs.
        """
        lo, _, fits = self.widest_bounds(z, r_hi, n_bisect)
        return np.where(fits, lo, -1.0)

    def widest_bounds(
        self,
        z: np.ndarray,
        r_hi: np.ndarray,
        n_bisect: int = 14,
        decided: Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], bool] | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """`widest`'s bisection as brackets: (lo, hi, fits), each (A,). Where ``fits``, `widest`
        is lo once every step has run, and lies in [lo, hi) after any of them; elsewhere it is -1.

        ``decided(lo, hi, fits, active)`` is asked after each step (the first: r = 0 only), and
        the bisection stops when it says True: a caller that only compares the widest discs
        stops as soon as the brackets settle the comparison. It may clear entries of ``active``
        (A,) for axes whose value no longer matters; their heights are dropped (the other axes'
        steps are the same: each axis's bisection is its own).
        """
        z = np.asarray(z, float)
        n_a = len(self.D)
        lo = np.zeros(n_a)
        hi = np.asarray(r_hi, float).copy()
        # the heights still in the running: their axes ai and the heights zk themselves
        ai = np.repeat(np.arange(n_a), z.shape[1])
        zk = z.ravel()
        alive = self.inside_at(ai, zk, np.zeros(len(ai)))
        any0 = np.zeros(n_a, bool)
        any0[ai[alive]] = True
        ai, zk = ai[alive], zk[alive]
        active = np.ones(n_a, bool)
        if decided is not None and decided(lo, hi, any0, active):
            return lo, hi, any0
        for _ in range(n_bisect):
            if not active.all():
                keep = active[ai]
                ai, zk = ai[keep], zk[keep]
            mid = 0.5 * (lo + hi)
            ok = self.inside_at(ai, zk, mid[ai]) if len(ai) else np.zeros(0, bool)
            hit = np.zeros(n_a, bool)
            hit[ai[ok]] = True
            lo, hi = np.where(hit, mid, lo), np.where(hit, hi, mid)
            keep = ok | ~hit[ai]  # an axis whose step failed keeps its heights
            ai, zk = ai[keep], zk[keep]
            if decided is not None and decided(lo, hi, any0, active):
                break
        return lo, hi, any0
