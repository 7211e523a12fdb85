"""ArucoSizer: marker pose, the IPPE ambiguity, target selection (Eq. 4-5), size (Eq. 6-9)."""

import functools

import cv2
import numpy as np
import pytest

from visgrasp.camera import Camera, pixels_to_marker_plane
from visgrasp.config import ArucoConfig, SizingConfig
from visgrasp.detect.sizing import ArucoSizer
from visgrasp.errors import MarkerError, MultipleMarkersError, NoMarkerError, NoTargetError
from visgrasp.records import Detection, ImuReading, MarkerPose
from visgrasp.sim.geometry import board_texture, render_board

from helpers import pose_looking_at, rect_bbox

CAM = Camera.paper_default()
RECT_CM = (6.0, 10.0)


@functools.lru_cache(maxsize=32)
def _scene(tilt_x, tilt_y, distance, offset, blur_sigma, noise_sigma):
    tex, board = board_texture(rect_cm=RECT_CM)
    rvec, tvec = pose_looking_at(tilt_x, tilt_y, distance, offset)
    img = render_board(
        tex, board, rvec, tvec, CAM, supersample=3, blur_sigma=blur_sigma, noise_sigma=noise_sigma
    )
    img.setflags(write=False)
    return img, rvec, tvec


def scene(tilt_x, tilt_y, distance=45.0, offset=(2.0, 3.0), blur_sigma=0.0, noise_sigma=0.0):
    return _scene(tilt_x, tilt_y, distance, tuple(offset), blur_sigma, noise_sigma)


# Tilts about the board's own x (pitch) and y (yaw) axes, up to 40 degrees.
TILTS = [
    (0, 0),
    (10, 0),
    (25, 0),
    (40, 0),
    (-20, 0),
    (-40, 0),
    (0, 15),
    (0, 30),
    (0, 40),
    (0, -40),
    (15, 15),
]


@pytest.mark.parametrize("tilt", TILTS)
def test_marker_position_within_2mm(tilt):
    img, rvec, tvec = scene(*tilt, blur_sigma=0.5, noise_sigma=2.0)
    marker = ArucoSizer(camera=CAM).detect_marker(img)
    assert np.linalg.norm(np.array(marker.tvec_cm) - tvec) * 10 < 2.0
    assert marker.reprojection_error_px < 0.5


@pytest.mark.parametrize("tilt", TILTS)
def test_size_of_rectangle_in_marker_plane_within_3pct(tilt):
    img, _, _ = scene(*tilt, blur_sigma=0.5, noise_sigma=2.0)
    sizer = ArucoSizer(camera=CAM, sizing=SizingConfig(plane="marker"))
    marker = sizer.detect_marker(img)
    size = sizer.measure(Detection(category="bottle", bbox_xyxy=rect_bbox(img)), marker)
    assert size.width_cm == pytest.approx(RECT_CM[0], rel=0.03)
    assert size.height_cm == pytest.approx(RECT_CM[1], rel=0.03)
    assert 0 < size.width_std_cm < 0.5 and 0 < size.height_std_cm < 0.5


def test_fronto_plane_is_paper_eq9_and_ignores_marker_rotation():
    img, _, _ = scene(30, 0)
    sizer = ArucoSizer(camera=CAM)
    marker = sizer.detect_marker(img)
    det = Detection(category="bottle", bbox_xyxy=(500.0, 200.0, 600.0, 400.0))
    size = sizer.measure(det, marker, plane="fronto")
    dz = marker.tvec_cm[2]
    assert size.width_cm == pytest.approx(100 / CAM.fx * dz, rel=1e-6)
    assert size.height_cm == pytest.approx(200 / CAM.fy * dz, rel=1e-6)


def test_pixels_to_marker_plane_recovers_marker_corners():
    img, _, _ = scene(30, 20)
    marker = ArucoSizer(camera=CAM).detect_marker(img)
    pts = pixels_to_marker_plane(np.array(marker.corners_px), marker, CAM)
    expected = np.array([[-1, 1, 0], [1, 1, 0], [1, -1, 0], [-1, -1, 0]], float)
    assert np.abs(pts - expected).max() < 0.02


def test_ambiguous_pose_widens_uncertainty_and_is_reported():
    img, _, _ = scene(8, 0, offset=(1.0, 0.5))  # nearly frontal: both IPPE solutions fit
    sizer = ArucoSizer(camera=CAM, sizing=SizingConfig(plane="marker"))
    marker = sizer.detect_marker(img)
    assert marker.ambiguous and marker.alternative_rvec is not None
    assert any("ambiguous" in w for w in sizer.marker_warnings(marker))
    det = Detection(category="bottle", bbox_xyxy=rect_bbox(img))
    size = sizer.measure(det, marker)
    alt = marker.model_copy(
        update={
            "rvec": marker.alternative_rvec,
            "tvec_cm": marker.alternative_tvec_cm,
            "ambiguous": False,
        }
    )
    alt_size = sizer.measure(det, alt, n_samples=0)
    assert size.width_std_cm >= abs(alt_size.width_cm - size.width_cm) / 2 - 1e-9
    assert size.height_std_cm >= abs(alt_size.height_cm - size.height_cm) / 2 - 1e-9


def test_orientation_prior_picks_the_pose_matching_the_imu():
    """Both IPPE solutions of a marker facing up in the world: the IMU says which is real."""
    sizer = ArucoSizer(camera=CAM, config=ArucoConfig(ambiguity_min_error_px=5.0))
    pitch = np.radians(35.0)
    up = np.array([0.0, -np.cos(pitch), -np.sin(pitch)])
    # true pose: marker normal = world up (glove level, IMU all zero)
    z = up
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.column_stack([x, y, z])
    tvec = np.array([3.0, 2.0, 40.0])
    obj = np.array([[-1, 1, 0], [1, 1, 0], [1, -1, 0], [-1, -1, 0]], float)
    corners = CAM.project(obj @ R.T + tvec)
    m = sizer.pose_from_corners(corners, 0, imu=ImuReading(roll_deg=0.0))
    assert m.pose_choice == "orientation-prior"
    assert np.allclose(cv2.Rodrigues(np.array(m.rvec))[0][:, 2], z, atol=0.05)
    # and with an IMU that says the glove is tipped over, the other solution wins
    m2 = sizer.pose_from_corners(corners, 0, imu=ImuReading(roll_deg=179.0))
    assert not np.allclose(cv2.Rodrigues(np.array(m2.rvec))[0][:, 2], z, atol=0.05)


def test_no_marker():
    img = np.full((720, 1280, 3), 128, np.uint8)
    with pytest.raises(NoMarkerError, match="no ArUco marker"):
        ArucoSizer(camera=CAM).detect_marker(img)


def test_several_markers_need_an_id():
    tex, board = board_texture(marker_id=3)
    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    tex[40:120, 40:120] = cv2.aruco.generateImageMarker(d, 7, 80)[..., None]
    rvec, tvec = pose_looking_at(0, 0, 40.0)
    img = render_board(tex, board, rvec, tvec, CAM)
    with pytest.raises(MultipleMarkersError, match=r"ids \[3, 7\]"):
        ArucoSizer(camera=CAM).detect_marker(img)
    assert ArucoSizer(ArucoConfig(marker_id=7), CAM).detect_marker(img).marker_id == 7
    with pytest.raises(NoMarkerError, match="marker id 9 not found"):
        ArucoSizer(ArucoConfig(marker_id=9), CAM).detect_marker(img)


def test_marker_too_small():
    img, _, _ = scene(0, 0, distance=45.0)
    with pytest.raises(MarkerError, match="px wide"):
        ArucoSizer(ArucoConfig(min_marker_side_px=80), CAM).detect_marker(img)


# ----------------------------------------------------------------------- target selection
def _marker_at(x, y) -> MarkerPose:
    return MarkerPose(
        marker_id=0,
        dictionary="DICT_4X4_50",
        side_cm=2.0,
        corners_px=((x - 25, y - 25), (x + 25, y - 25), (x + 25, y + 25), (x - 25, y + 25)),
        center_px=(x, y),
        rvec=(3.14, 0, 0),
        tvec_cm=(0, 0, 40),
        reprojection_error_px=0.1,
        tilt_deg=0,
    )


def _box(cx, cy, cat="cup", score=0.9, half=40):
    return Detection(
        category=cat, bbox_xyxy=(cx - half, cy - half, cx + half, cy + half), score=score
    )


M = _marker_at(640, 400)


@pytest.mark.parametrize(
    "dets, handedness, expected",
    [
        ([_box(540, 400), _box(740, 400)], "right", 0),  # equal distance: right of marker penalised
        ([_box(540, 400), _box(740, 400)], "left", 1),  # mirrored for a left-handed glove
        ([_box(640, 300), _box(640, 500)], "right", 1),  # above penalised (image y down)
        ([_box(640, 300), _box(640, 500)], "left", 1),
        ([_box(700, 400), _box(400, 400)], "right", 0),  # much nearer wins despite being right
        (
            [_box(540, 400, score=0.8), _box(540, 400, score=0.95)],
            "right",
            1,
        ),  # tie -> higher score
        ([_box(540, 400, score=0.9), _box(540, 400, score=0.9)], "right", 0),  # full tie -> first
        ([_box(900, 100)], "right", 0),  # a single object is the target
    ],
)
def test_target_selection_table(dets, handedness, expected):
    sizer = ArucoSizer(ArucoConfig(handedness=handedness), CAM)
    sel = sizer.select_target(dets, M)
    assert sel.index == expected
    assert sel.target == dets[expected]
    assert len(sel.distances) == len(dets)


def test_selection_distance_formula():
    sizer = ArucoSizer(ArucoConfig(w0=0.3, w1=0.2), CAM)
    d = sizer.selection_distances([_box(700, 350)], M)[0]
    assert d == pytest.approx(0.3 * 60 + 0.2 * 50 + np.hypot(60, 50))


def test_no_object_and_too_far():
    sizer = ArucoSizer(camera=CAM)
    with pytest.raises(NoTargetError, match="no graspable object"):
        sizer.select_target([], M)
    far = ArucoSizer(ArucoConfig(max_target_distance_px=100), CAM)
    with pytest.raises(NoTargetError, match="within 100 px"):
        far.select_target([_box(1000, 400)], M)
