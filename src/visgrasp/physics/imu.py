"""Glove orientation from a raw 9-DoF IMU window: gyro bias, magnetometer hard/soft-iron
calibration by recursive least squares (ellipsoid fit), and an extended Kalman filter.

Quaternions are (w, x, y, z), glove -> world (world z up, x towards magnetic north), as
`ImuReading`. docs/physics.md ("IMU") compares this with the `ahrs` and `imufusion` packages.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import ImuError
from ..glove import G_MPS2
from ..records import ImuCalibration, ImuReading, ImuSample, ImuWindow


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def quat_from_matrix(r: np.ndarray) -> np.ndarray:
    w = math.sqrt(max(0.0, 1 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    x = math.copysign(math.sqrt(max(0.0, 1 + r[0, 0] - r[1, 1] - r[2, 2])) / 2, r[2, 1] - r[1, 2])
    y = math.copysign(math.sqrt(max(0.0, 1 - r[0, 0] + r[1, 1] - r[2, 2])) / 2, r[0, 2] - r[2, 0])
    z = math.copysign(math.sqrt(max(0.0, 1 - r[0, 0] - r[1, 1] + r[2, 2])) / 2, r[1, 0] - r[0, 1])
    q = np.array([w, x, y, z])
    return q / np.linalg.norm(q)


def rpy_deg(q: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw (intrinsic Z-Y-X, degrees) of a glove -> world quaternion."""
    r = quat_to_matrix(q)
    pitch = math.degrees(math.asin(max(-1.0, min(1.0, -r[2, 0]))))
    roll = math.degrees(math.atan2(r[2, 1], r[2, 2]))
    yaw = math.degrees(math.atan2(r[1, 0], r[0, 0]))
    return roll, pitch, yaw


def _axis_angle(v: np.ndarray) -> np.ndarray:
    ang = float(np.linalg.norm(v))
    if ang < 1e-12:
        return np.array([1.0, 0.5 * v[0], 0.5 * v[1], 0.5 * v[2]])
    a = v / ang
    return np.concatenate([[math.cos(ang / 2)], math.sin(ang / 2) * a])


# ---------------------------------------------------------------------------- calibration
def gyro_bias(window: ImuWindow) -> np.ndarray:
    """Gyro bias (rad/s): the mean rate over a window held still (raises if it was not still)."""
    g = np.array([s.gyro_rps for s in window.samples])
    a = np.array([s.accel_mps2 for s in window.samples])
    if np.std(a, axis=0).max() > 0.5 or np.ptp(g, axis=0).max() > 0.2:
        raise ImuError("gyro bias needs a window held still: accel_mps2 / gyro_rps vary too much")
    return g.mean(axis=0)


class EllipsoidRLS:
    """Recursive least squares fit of a * x^2 + b y^2 + c z^2 + 2d xy + 2e xz + 2f yz + 2g x +
    2h y + 2i z = 1 to raw magnetometer samples; gives hard iron (centre) and soft iron (the
    symmetric matrix mapping the ellipsoid onto a sphere of the field's magnitude)."""

    def __init__(self, forgetting: float = 1.0, p0: float = 1e3):
        self.theta = np.zeros(9)
        self.p = np.eye(9) * p0
        self.lam = forgetting
        self.n = 0
        self._norms: list[float] = []

    def update(self, m: np.ndarray) -> None:
        x, y, z = (float(v) for v in m)
        s = 1e-2  # scale to keep the regressors O(1) for fields of tens of uT
        x, y, z = x * s, y * s, z * s
        phi = np.array([x * x, y * y, z * z, 2 * x * y, 2 * x * z, 2 * y * z, 2 * x, 2 * y, 2 * z])
        pphi = self.p @ phi
        k = pphi / (self.lam + phi @ pphi)
        self.theta = self.theta + k * (1.0 - phi @ self.theta)
        self.p = (self.p - np.outer(k, pphi)) / self.lam
        self.n += 1

    def solution(self, field_ut: float | None = None) -> tuple[np.ndarray, np.ndarray, float]:
        """(hard iron uT, soft iron 3x3, field magnitude uT)."""
        if self.n < 9:
            raise ImuError(f"magnetometer calibration needs at least 9 samples, got {self.n}")
        a, b, c, d, e, f, g, h, i = self.theta
        m = np.array([[a, d, e], [d, b, f], [e, f, c]])
        u = np.array([g, h, i])
        try:
            centre = -np.linalg.solve(m, u)
        except np.linalg.LinAlgError:
            raise ImuError(
                "magnetometer samples do not span an ellipsoid (rotate the glove through all axes)"
            ) from None
        k = 1.0 + u @ np.linalg.solve(m, u)
        mn = m / k
        w, v = np.linalg.eigh(mn)
        if not (w > 0).all():
            raise ImuError(
                "magnetometer samples do not fit an ellipsoid (rotate the glove through all axes)"
            )
        sqrt_m = v @ np.diag(np.sqrt(w)) @ v.T  # unit sphere: |sqrt_m (x - c)| = 1 (scaled units)
        hard = centre / 1e-2
        field = field_ut if field_ut is not None else 50.0
        soft = field * sqrt_m * 1e-2
        return hard, soft, float(field)


def calibrate_magnetometer(
    mag_ut: np.ndarray, field_ut: float | None = None
) -> tuple[np.ndarray, np.ndarray, float]:
    """RLS ellipsoid fit over samples (n, 3); `field_ut` None: keep the mean radius of the data."""
    rls = EllipsoidRLS()
    mags = np.asarray(mag_ut, dtype=float)
    for m in mags:
        rls.update(m)
    hard, soft, _ = rls.solution(1.0)
    if field_ut is None:  # unit sphere -> scale by the mean raw radius about the centre
        field_ut = float(np.mean(np.linalg.norm(mags - hard, axis=1)))
    return hard, soft * field_ut, float(field_ut)


# ---------------------------------------------------------------------------- EKF
class OrientationEkf:
    """EKF over (quaternion, gyro bias): gyro prediction, accelerometer (gravity direction) and
    calibrated magnetometer (field direction) updates. Reference field from the first samples.

    >>> from visgrasp.physics.imu import synthetic_window
    >>> win, truth = synthetic_window(seed=1, gyro_bias_rps=(0.0, 0.0, 0.0))
    >>> r = OrientationEkf().fuse(win)
    >>> abs(r.roll_deg - truth[0]) < 1 and abs(r.pitch_deg - truth[1]) < 1 and abs(r.yaw_deg - truth[2]) < 3
    True
    """

    def __init__(
        self,
        calibration: ImuCalibration | None = None,
        gyro_noise: float = 0.01,
        bias_noise: float = 1e-4,
        accel_noise: float = 0.05,
        mag_noise: float = 0.05,
    ):
        self.cal = calibration or ImuCalibration()
        self.qg, self.qb, self.ra, self.rm = gyro_noise, bias_noise, accel_noise, mag_noise

    def _prep(self, s: ImuSample) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        c = self.cal
        acc = np.asarray(s.accel_mps2) - np.asarray(c.accel_bias_mps2)
        gyr = np.asarray(s.gyro_rps) - np.asarray(c.gyro_bias_rps)
        mag = None
        if s.mag_ut is not None:
            mag = np.asarray(c.mag_soft_iron) @ (
                np.asarray(s.mag_ut) - np.asarray(c.mag_hard_iron_ut)
            )
        return acc, gyr, mag

    @staticmethod
    def _initial(acc: np.ndarray, mag: np.ndarray | None) -> np.ndarray:
        up = acc / np.linalg.norm(acc)  # world z in the glove frame
        if mag is None:
            ref = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        else:
            ref = mag
        east = np.cross(up, ref)  # world y = z x north
        east /= np.linalg.norm(east)
        north = np.cross(east, up)
        r_glove_from_world = np.column_stack(
            [north, east, up]
        )  # columns: world axes in glove frame
        return quat_from_matrix(r_glove_from_world.T)

    def _h(self, q: np.ndarray, m_ref: np.ndarray | None) -> np.ndarray:
        rt = quat_to_matrix(q).T
        out = [rt @ np.array([0.0, 0.0, 1.0])]
        if m_ref is not None:
            out.append(rt @ m_ref)
        return np.concatenate(out)

    def fuse(self, window: ImuWindow | dict) -> ImuReading:
        win = window if isinstance(window, ImuWindow) else ImuWindow.parse(window)
        acc0, _, mag0 = self._prep(win.samples[0])
        if not np.linalg.norm(acc0) > 1.0:
            raise ImuError(
                "IMU window field 'samples[0].accel_mps2' is near zero: cannot find gravity"
            )
        q = self._initial(acc0, mag0)
        m_ref = None
        if mag0 is not None:
            m_world = quat_to_matrix(q) @ (mag0 / np.linalg.norm(mag0))
            m_ref = np.array([math.hypot(m_world[0], m_world[1]), 0.0, m_world[2]])
        x = np.concatenate([q, np.zeros(3)])
        p = np.diag([1e-2] * 4 + [1e-4] * 3)
        t_prev = win.samples[0].timestamp_s
        for s in win.samples[1:]:
            acc, gyr, mag = self._prep(s)
            dt = s.timestamp_s - t_prev
            t_prev = s.timestamp_s

            # predict: q <- q * exp(0.5 (w - b) dt)
            def f(xx, gyr=gyr, dt=dt):
                qn = quat_mul(xx[:4], _axis_angle((gyr - xx[4:]) * dt))
                return np.concatenate([qn, xx[4:]])

            fx = f(x)
            jf = _jacobian(f, x)
            qd = np.diag([self.qg * dt] * 4 + [self.qb * dt] * 3) ** 2 + np.diag([1e-12] * 7)
            x, p = fx, jf @ p @ jf.T + qd
            x[:4] /= np.linalg.norm(x[:4])
            # update with the measured directions
            z = [acc / np.linalg.norm(acc)]
            use_mag = m_ref is not None and mag is not None
            if use_mag:
                z.append(mag / np.linalg.norm(mag))
            z = np.concatenate(z)
            ref = m_ref / np.linalg.norm(m_ref) if use_mag else None

            def h(xx, ref=ref):
                return self._h(xx[:4], ref)

            # accelerometers see gravity only when the hand does not accelerate: trust them less then
            a_dev = abs(np.linalg.norm(acc) - G_MPS2) / G_MPS2
            r_acc = (self.ra * (1.0 + 20.0 * a_dev)) ** 2
            rdiag = [r_acc] * 3 + ([self.rm**2] * 3 if use_mag else [])
            jh = _jacobian(h, x)
            sm = jh @ p @ jh.T + np.diag(rdiag)
            k = p @ jh.T @ np.linalg.inv(sm)
            x = x + k @ (z - h(x))
            p = (np.eye(7) - k @ jh) @ p
            x[:4] /= np.linalg.norm(x[:4])
        q = x[:4] * (1 if x[0] >= 0 else -1)
        roll, pitch, yaw = rpy_deg(q)
        last = win.samples[-1]
        return ImuReading(
            roll_deg=roll,
            pitch_deg=pitch,
            yaw_deg=yaw,
            quaternion_wxyz=tuple(float(v) for v in q),
            accel_mps2=last.accel_mps2,
            gyro_dps=tuple(math.degrees(v) for v in last.gyro_rps),
            timestamp_s=last.timestamp_s,
        )


def _jacobian(fn, x: np.ndarray, eps: float = 1e-6) -> np.ndarray:
    f0 = fn(x)
    j = np.empty((f0.size, x.size))
    for i in range(x.size):
        dx = np.zeros_like(x)
        dx[i] = eps
        j[:, i] = (fn(x + dx) - f0) / eps
    return j


def orientation_from_window(
    window: ImuWindow | dict, calibration: ImuCalibration | None = None, method: str = "auto"
) -> ImuReading:
    """The glove's orientation at the end of a raw window.

    method "ahrs": the `ahrs` package's EKF (extra `imu`), fed calibrated samples and the magnetic
    dip that visgrasp measures on the first sample (ahrs needs it given); "visgrasp": the EKF of
    this module (no dependency; gyro bias in its state); "auto": ahrs when installed.
    benchmarks/imu_fusion.py compares them (docs/benchmarks.md, "imu-fusion").
    """
    win = window if isinstance(window, ImuWindow) else ImuWindow.parse(window)
    if method == "auto":
        try:
            import ahrs  # noqa: F401

            method = "ahrs"
        except ImportError:
            method = "visgrasp"
    if method == "visgrasp":
        return OrientationEkf(calibration).fuse(win)
    if method != "ahrs":
        raise ImuError(f"unknown IMU fusion method '{method}'; choose auto, ahrs or visgrasp")
    return _fuse_with_ahrs(win, calibration or ImuCalibration())


def _fuse_with_ahrs(win: ImuWindow, cal: ImuCalibration) -> ImuReading:
    from ..errors import require

    filters = require("ahrs.filters", "imu")
    ekf = OrientationEkf(cal)
    prepped = [ekf._prep(s) for s in win.samples]
    acc = np.array([p[0] for p in prepped])
    gyr = np.array([p[1] for p in prepped])
    if not np.linalg.norm(acc[0]) > 1.0:
        raise ImuError("IMU window field 'samples[0].accel_mps2' is near zero: cannot find gravity")
    t = np.array([s.timestamp_s for s in win.samples])
    rate = 1.0 / float(np.median(np.diff(t)))
    kw = {}
    if all(p[2] is not None for p in prepped):
        mag = np.array([p[2] for p in prepped])
        q0 = OrientationEkf._initial(acc[0], mag[0])
        m_world = quat_to_matrix(q0) @ (mag[0] / np.linalg.norm(mag[0]))
        dip_deg = math.degrees(math.atan2(-m_world[2], math.hypot(m_world[0], m_world[1])))
        kw = dict(mag=mag, magnetic_ref=-dip_deg)  # ahrs' NED frame: the dip counts downwards
    e = filters.EKF(gyr=gyr, acc=acc, frequency=rate, frame="NED", **kw)
    q = np.asarray(e.Q[-1], dtype=float)
    q = q / np.linalg.norm(q) * (1 if q[0] >= 0 else -1)
    roll, pitch, yaw = rpy_deg(q)
    last = win.samples[-1]
    return ImuReading(
        roll_deg=roll,
        pitch_deg=pitch,
        yaw_deg=yaw,
        quaternion_wxyz=tuple(float(v) for v in q),
        accel_mps2=last.accel_mps2,
        gyro_dps=tuple(math.degrees(v) for v in last.gyro_rps),
        timestamp_s=last.timestamp_s,
    )


# ---------------------------------------------------------------------------- synthetic data
def synthetic_window(
    seed: int = 0,
    duration_s: float = 3.0,
    rate_hz: float = 100.0,
    *,
    gyro_bias_rps=(0.01, -0.02, 0.015),
    hard_iron_ut=(0.0, 0.0, 0.0),
    soft_iron=None,
    noise: bool = True,
    calibration: ImuCalibration | None = None,
) -> tuple[ImuWindow, tuple[float, float, float]]:
    """A raw window from a known smooth rotation (still for the first 0.5 s), and the true final
    roll/pitch/yaw. Field 48 uT, dip 60 deg; the magnetometer sees soft @ m + hard."""
    rng = np.random.default_rng(seed)
    n = int(duration_s * rate_hz)
    dt = 1.0 / rate_hz
    w_amp = rng.uniform(-1.2, 1.2, 3)
    q = quat_from_matrix(np.eye(3))
    q = quat_mul(q, _axis_angle(rng.uniform(-0.6, 0.6, 3)))
    dip = math.radians(60)
    m_world = 48.0 * np.array([math.cos(dip), 0.0, -math.sin(dip)])
    d = np.eye(3) if soft_iron is None else np.asarray(soft_iron, dtype=float)
    samples = []
    for k in range(n):
        t = k * dt
        still = t < 0.5 or t > duration_s - 0.3
        w = np.zeros(3) if still else w_amp * math.sin(math.pi * (t - 0.5) / (duration_s - 0.8))
        rt = quat_to_matrix(q).T
        acc = rt @ np.array([0.0, 0.0, G_MPS2])
        mag = d @ (rt @ m_world) + np.asarray(hard_iron_ut)
        gyr = w + np.asarray(gyro_bias_rps)
        if noise:
            acc = acc + rng.normal(0, 0.03, 3)
            gyr = gyr + rng.normal(0, 0.002, 3)
            mag = mag + rng.normal(0, 0.3, 3)
        samples.append(
            ImuSample(timestamp_s=t, accel_mps2=tuple(acc), gyro_rps=tuple(gyr), mag_ut=tuple(mag))
        )
        q = quat_mul(q, _axis_angle(w * dt))
        q /= np.linalg.norm(q)
    # the truth at the last sample's time is the orientation before the last integration step
    q_last = quat_mul(q, _axis_angle(-w * dt))
    return ImuWindow(samples=samples), rpy_deg(q_last)
