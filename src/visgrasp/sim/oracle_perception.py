"""Oracle perception for the end-to-end trials: a rendered scene's true detections and marker pose.

The default pipeline runs on the same image with only its detector and marker detection replaced
by the scene's ground truth, so a trial can tell the detector's failures from everything after it.
"""

from __future__ import annotations

import math

import numpy as np

from ..records import Detection, MarkerPose


class TrueMarkerSizer:
    """A pipeline's sizer whose marker detection returns the scene's true pose.

    Everything else (target choice, sizing, warnings) is the wrapped sizer's own.
    """

    def __init__(self, inner, pose: MarkerPose):
        self._inner = inner
        self._pose = pose

    def detect_marker(self, image_bgr, imu=None, camera=None, roi_xyxy=None) -> MarkerPose:
        return self._pose

    def find_marker_roi(self, gray, scale: float = 0.5, margin_px: int = 48):
        return None  # no search: the pose is known

    def __getattr__(self, name: str):
        return getattr(self._inner, name)


def true_marker_pose(scene, dictionary: str, side_cm: float, marker_id: int) -> MarkerPose:
    """The rendered marker's exact pose, with world up from the scene's camera pitch (what the
    glove IMU consistent with the scene gives), as `MarkerPose`."""
    import cv2

    from .render import world_up

    rvec = np.asarray(scene.marker_rvec, float).reshape(3)
    tvec = np.asarray(scene.marker_tvec_cm, float).reshape(3)
    corners = np.asarray(scene.marker_corners_px, float).reshape(4, 2)
    normal = cv2.Rodrigues(rvec)[0][:, 2]
    to_cam = -tvec / np.linalg.norm(tvec)
    tilt = math.degrees(math.acos(float(np.clip(abs(normal @ to_cam), 0.0, 1.0))))
    up = world_up(float(scene.scene["camera_pitch_deg"]))
    centre = corners.mean(axis=0)
    return MarkerPose(
        marker_id=int(marker_id),
        dictionary=dictionary,
        side_cm=float(side_cm),
        corners_px=tuple(tuple(map(float, c)) for c in corners),
        center_px=(float(centre[0]), float(centre[1])),
        rvec=tuple(map(float, rvec)),
        tvec_cm=tuple(map(float, tvec)),
        reprojection_error_px=0.0,
        tilt_deg=tilt,
        pose_choice="ground-truth",
        world_up_cam=tuple(map(float, up)),
        world_up_source="imu",
    )


def true_detections(scene) -> list[Detection]:
    """Every visible object of the scene (target and distractors) as a detection with its true
    category and box, score 1 and no mask: the pipeline's own target choice and segmentation run."""
    return [
        Detection(
            category=o["category"],
            bbox_xyxy=tuple(map(float, o["bbox_xyxy"])),
            score=1.0,
            source="oracle",
        )
        for o in scene.objects
    ]


def oracle_pipeline(pipeline, scene, scene_config):
    """A pipeline sharing `pipeline`'s config, material classifier, weight model and planner, with
    the scene's true detections and marker pose in place of its detector and marker search."""
    from ..detect.detector import GivenBoxesDetector
    from ..pipeline import Pipeline

    pose = true_marker_pose(
        scene, pipeline.config.aruco.dictionary, scene_config.marker_side_cm, scene_config.marker_id
    )
    return Pipeline(
        pipeline.config,
        detector=GivenBoxesDetector(true_detections(scene)),
        material_classifier=pipeline.material_classifier,
        sizer=TrueMarkerSizer(pipeline.sizer, pose),
        weight_model=pipeline.weight_model,
        planner=pipeline.planner,
        load_default_material_classifier=False,
    )
