"""The pipeline: image + IMU -> detections -> marker and target -> size -> material -> weight ->
grasp plan, with per-stage timings and warnings, as one call (`run`) or stage by stage.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from .camera import Camera
from .config import PipelineConfig
from .detect.aruco import ArucoSizer
from .detect.detector import Detector, build_detector
from .detect.occlusion import assess_occlusion, occlusion_warning, plan_for_upper_bound, widen_size
from .detect.multipass import detect_with_marker, wrap_for_config

from .errors import (
    ConfigError,
    ImuError,
    InputError,
    MaterialError,
    MissingDependencyError,
    PlanningError,
    VisgraspError,
    WeightsFileError,
    from_validation,
)
from .images import is_colourless, load_image
from .physics.force import ForcePlanner
from .physics.weight import WeightModel
from .records import (
    Detection,
    GraspPlan,
    GraspResult,
    ImuReading,
    MarkerPose,
    MaterialEstimate,
    ObjectSize,
    TargetSelection,
    WeightEstimate,
)

STAGES = ("detect", "marker", "target", "size", "material", "weight", "plan")


class Pipeline:
    """Composes the stages. Every stage can be replaced by an object with the same method.

    Thread safety: `run` and `step_through` may be called from several threads on one Pipeline.
    The stages that hold mutable state (the cv2.dnn detector net, the ArUco detector, the
    material classifier, a lazily built detector) run under one lock per Pipeline; the rest of a
    run (GrabCut, sizing, weight, planning) works on per-call data. Replacement stages are called
    under the same lock, so they need not be thread-safe themselves. For parallel throughput use
    one Pipeline per thread.

    >>> from visgrasp.detect.detector import GivenBoxesDetector
    >>> pipe = Pipeline(detector=GivenBoxesDetector([]), load_default_material_classifier=False)
    >>> pipe.run(np.zeros((720, 1280, 3), np.uint8))
    Traceback (most recent call last):
    ...
    visgrasp.errors.NoMarkerError: no ArUco marker of DICT_4X4_50 found in the image (is the glove's marker in view and well lit?)
    """

    def __init__(
        self,
        config: PipelineConfig | None = None,
        detector: Detector | None = None,
        material_classifier: Any | None = None,
        sizer: ArucoSizer | None = None,
        weight_model: WeightModel | None = None,
        planner: ForcePlanner | None = None,
        load_default_material_classifier: bool = True,
        imu_calibration=None,
        load_in_background: bool = False,
    ):
        self.config = config or PipelineConfig()
        self.camera = Camera.from_config(self.config.camera)
        self._detector = detector
        self.sizer = sizer or ArucoSizer(self.config.aruco, self.camera, self.config.sizing)
        self.weight_model = weight_model or WeightModel(self.config.weight)
        self.planner = planner or ForcePlanner(self.config.force)
        # an ImuCalibration (or the path of its JSON file) for raw IMU windows; None: uncalibrated
        if imu_calibration is not None and not type(imu_calibration).__name__ == "ImuCalibration":
            from .records import ImuCalibration

            imu_calibration = ImuCalibration.from_file(imu_calibration)
        self.imu_calibration = imu_calibration
        self._material_classifier = material_classifier
        self._lock = threading.RLock()  # guards the stateful stages (see the class docstring)
        self._material_load_note: str | None = None
        self._material_loader: threading.Thread | None = None
        self._detector_loader: threading.Thread | None = None
        self._detector_error: BaseException | None = None
        if detector is None and load_in_background:
            # the cv2.dnn graph load and its first forward pass run in C++ without the GIL: they
            # overlap the imports and the marker search (docs/benchmarks.md, cold start)
            self._detector_loader = threading.Thread(target=self._load_detector, daemon=True,
                                                     name="visgrasp-detector-load")
            self._detector_loader.start()
        if material_classifier is None and load_default_material_classifier:
            if load_in_background and self.config.material.checkpoint is None:
                # the classifier's load (ONNX Runtime's session, or torch's import) overlaps the
                # marker, detector and sizing work (OpenCV releases the GIL); `visgrasp run` uses
                # it (docs/benchmarks.md, cold start). Only the shipped weights load this way:
                # their failures are notes, never errors to raise later.
                self._material_loader = threading.Thread(target=self._load_material_in_background,
                                                         name="visgrasp-material-load")
                self._material_loader.start()
            else:
                self._load_material()

    def _load_material(self) -> None:
        self._material_classifier, self._material_load_note = _load_material_classifier(self.config)

    # Loading in the background, the classifier waits for the detector: the detector is needed
    # right after the marker, the classifier only after the sizing, and on 2 cores the two loads
    # would otherwise share the one core the main thread leaves free.
    material_after_detector: bool = True

    def _load_material_in_background(self) -> None:
        first = self._detector_loader
        if first is not None and self.material_after_detector:
            first.join()
        self._load_material()

    def _load_detector(self) -> None:
        try:
            base = build_detector(self.config.detector)
            if hasattr(base, "warm_up"):
                base.warm_up()
            self._detector = wrap_for_config(base, self.config.detector)
        except BaseException as exc:  # raised where the detector is first used, as without a thread
            self._detector_error = exc

    @property
    def material_classifier(self) -> Any | None:
        loader = self._material_loader
        if loader is not None:  # loading in the background: wait for it
            loader.join()
            self._material_loader = None
        return self._material_classifier

    @material_classifier.setter
    def material_classifier(self, value: Any | None) -> None:
        if self._material_loader is not None:
            self._material_loader.join()
            self._material_loader = None
        self._material_classifier = value

    @classmethod
    def default(cls, config: PipelineConfig | str | Path | None = None) -> Pipeline:
        """The pipeline with every default stage (COCO SSD detector, shipped material weights)."""
        if isinstance(config, (str, Path)):
            config = PipelineConfig.load(config)
        return cls(config)

    @property
    def detector(self) -> Detector:
        loader = self._detector_loader
        if loader is not None:  # loading in the background: wait for it
            loader.join()
            self._detector_loader = None
            if self._detector_error is not None:
                err, self._detector_error = self._detector_error, None
                raise err
        with self._lock:
            if self._detector is None:  # built on first use: loading the graph takes ~0.2 s
                self._detector = wrap_for_config(build_detector(self.config.detector), self.config.detector)
            return self._detector

    # ------------------------------------------------------------------------------------ run
    def run(
        self, image: np.ndarray | str | Path, imu: ImuReading | None = None, material: str | None = None
    ) -> GraspResult:
        """Run every stage; raises the first stage error (with `.partial` holding the result so far)."""
        result = None
        for name, record in self.step_through(image, imu, material):
            if name == "result":
                result = record
        assert result is not None
        return result

    def stream(self, frames, imu_stream=None, options=None, material: str | None = None):
        """Yield a `visgrasp.stream.StreamFrame` per frame of `frames` (arrays, paths, or None for a
        dropped frame), with the IMU readings of `imu_stream` taken one per frame (see visgrasp.stream)."""
        from .stream import stream

        return stream(self, frames, imu_stream, options, material)

    def step_through(
        self, image: np.ndarray | str | Path, imu: ImuReading | None = None, material: str | None = None
    ) -> Iterator[tuple[str, Any]]:
        """Yield (stage name, record) after each stage, then ("result", GraspResult)."""
        if isinstance(imu, dict) and "samples" in imu:  # a short raw window: fuse it (EKF)
            from .records import ImuWindow

            imu = ImuWindow.parse(imu)
        if imu is not None and type(imu).__name__ == "ImuWindow":
            from .physics.imu import orientation_from_window

            imu = orientation_from_window(imu, self.imu_calibration)
        if imu is not None and not isinstance(imu, ImuReading):
            if not isinstance(imu, dict):
                raise ImuError(f"IMU reading must be an ImuReading or a dict, got {type(imu).__name__}")
            imu = ImuReading.parse_input(imu, "IMU reading")
        if material is not None and not isinstance(material, str):
            raise ConfigError(f"material must be a name such as 'glass', got {type(material).__name__}")
        state: dict[str, Any] = {"imu": imu, "timings_ms": {}, "warnings": []}
        t0 = time.perf_counter()
        try:
            img, notes = load_image(image)
            state["warnings"].extend(notes)
            colourless = is_colourless(img)
            h, w = img.shape[:2]
            state["image_size"] = (w, h)
            camera = self._camera_for(w, h, state["warnings"])
            state["timings_ms"]["load"] = (time.perf_counter() - t0) * 1000.0

            with _timed(state, "marker"), self._lock:
                marker: MarkerPose = self._detect_marker(img, imu, camera)
                state["marker"] = marker
                state["warnings"].extend(self.sizer.marker_warnings(marker))
            yield "marker", marker

            t_setup = time.perf_counter()
            detector = self.detector  # built on first use; model loading is timed apart
            setup_ms = (time.perf_counter() - t_setup) * 1000.0
            if setup_ms > 1.0:
                state["timings_ms"]["model_load"] = setup_ms
            with _timed(state, "detect"), self._lock:  # cv2.dnn nets are not re-entrant
                dets: list[Detection] = detect_with_marker(detector, img, marker.corners_px)
                dets = [d for d in dets if not _covers_marker_only(d, marker)]
                state["detections"] = dets
            yield "detect", dets

            with _timed(state, "target"):
                sel: TargetSelection = self.sizer.select_target(dets, marker)
                state["selection"], state["target"] = sel, sel.target
                occ = assess_occlusion(sel.index, dets, (w, h), self.config.detector.occlusion)
                state["occlusion"] = occ
                if (note := occlusion_warning(occ, dets)) is not None:
                    state["warnings"].append(note)
            yield "target", sel

            with _timed(state, "size"):
                mask = None
                if self.config.sizing.method == "mask" and sel.target.mask is None:
                    if colourless:
                        # GrabCut separates by colour: on a grey frame its models degenerate and a
                        # sliver can still span the box one way (the demo bottle: 2.9 x 21.1 cm,
                        # fitted as lying). Measure the box itself, as the sizing config says.
                        state["warnings"].append(
                            "colourless frame: no segmentation inside the target box, the box itself was measured"
                        )
                    else:
                        from .detect.mask_sizing import refine_mask_in_box

                        # GrabCut inside the box
                        mask = refine_mask_in_box(img, sel.target.bbox_xyxy, notes=state["warnings"])
                size: ObjectSize = self.sizer.measure(sel.target, marker, mask=mask, camera=camera)
                size = widen_size(size, occ, self.config.detector.occlusion)  # occluded: a lower bound
                state["size"] = size
                state["warnings"].extend(size.notes)
                rel = max(size.width_std_cm / size.width_cm, size.height_std_cm / size.height_cm)
                if rel > 0.15:
                    state["warnings"].append(f"size uncertainty is high ({rel:.0%} of the size)")
            yield "size", size

            with _timed(state, "material"):
                mat: MaterialEstimate = self._material(img, sel.target, material, state["warnings"], colourless)
                state["material"] = mat
            yield "material", mat

            with _timed(state, "weight"):
                if mat.source == "conservative":
                    mat, weight, plan = self._conservative(sel.target.category, size, mat, imu, occ.occluded)
                    state["material"] = mat
                    state["warnings"].append(
                        f"conservative material for planning: {mat.label} (the most force), capped at "
                        f"{plan.force_cap_n:.1f} N (the most fragile plausible material)"
                    )
                else:
                    weight = self.weight_model.estimate(sel.target.category, size, mat.label)
                    if occ.occluded:
                        weight = plan_for_upper_bound(weight)
                    plan = None
                state["weight"] = weight
                state["warnings"].extend(weight.assumptions)
            yield "weight", weight

            with _timed(state, "plan"):
                if self.config.force.planning == "quantile":  # Monte Carlo over size, material, fill, mu
                    from .physics.uncertainty import UncertaintyPlanner

                    uplanner = UncertaintyPlanner(self.planner, self.weight_model)
                    plan = uplanner.plan(sel.target.category, size, mat, imu)
                    state["warnings"].extend(uplanner.warnings(plan))
                else:
                    if plan is None:
                        plan = self.planner.plan(sel.target.category, weight, mat.label, imu)
                    state["warnings"].extend(self.planner.plan_warnings(plan))
                if occ.occluded:
                    plan = plan.model_copy(update={"target_occluded": True})
                state["plan"] = plan
                if imu is None:
                    state["warnings"].append(
                        "no IMU reading: glove orientation unknown, planned for the worst orientation"
                    )
            yield "plan", plan
        except VisgraspError as exc:
            exc.partial = _result(state)  # type: ignore[attr-defined]
            raise
        except ValidationError as exc:
            # a stage built a record its own checks refuse (e.g. a weight that overflowed): no
            # plan rather than a wrong one, and one line naming the field
            err = from_validation(exc, f"pipeline stage '{_last_stage(state)}' produced an invalid record",
                                  PlanningError)
            err.partial = _result(state)  # type: ignore[attr-defined]
            raise err from None
        state["timings_ms"]["total"] = (time.perf_counter() - t0) * 1000.0 - state["timings_ms"].get("model_load", 0.0)
        yield "result", _result(state)

    # ------------------------------------------------------------------------------ helpers
    # The marker is first looked for on the frame downscaled by this factor, then read at full
    # resolution in the region found (the same corners as a full-frame search, at a fraction of
    # its cost: docs/benchmarks.md); None searches the full frame only.
    marker_coarse_scale: float | None = 0.5

    def _detect_marker(self, img: np.ndarray, imu: ImuReading | None, camera: Camera,
                       roi: tuple[int, int, int, int] | None = None, sizer: Any | None = None) -> MarkerPose:
        import cv2

        from .errors import MarkerError

        sizer = sizer or self.sizer
        if roi is None and self.marker_coarse_scale is not None and hasattr(sizer, "find_marker_roi"):
            gray = img if img.ndim == 2 else cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
            roi = sizer.find_marker_roi(gray, self.marker_coarse_scale)
            img = gray
        if roi is not None:
            try:
                return sizer.detect_marker(img, imu=imu, camera=camera, roi_xyxy=roi)
            except MarkerError:
                pass  # not (only) there: the full-frame search decides, with its own error
        return sizer.detect_marker(img, imu=imu, camera=camera)

    def _camera_for(self, w: int, h: int, warnings: list[str]) -> Camera:
        cam = self.camera
        if (w, h) == (cam.width, cam.height):
            return cam
        if not self.config.camera.scale_to_image:
            raise ConfigError(
                f"image is {w}x{h} but the camera is calibrated for {cam.width}x{cam.height} "
                "(set camera.scale_to_image = true to rescale the intrinsics)"
            )
        if abs(w / h - cam.width / cam.height) > 0.01:
            warnings.append(
                f"image aspect {w}x{h} differs from the calibration's {cam.width}x{cam.height}: "
                "intrinsics rescaled per axis, sizes may be off (calibrate at this resolution)"
            )
        else:
            warnings.append(f"camera intrinsics rescaled from {cam.width}x{cam.height} to {w}x{h}")
        return cam.scaled_to(w, h)

    def _check_material_label(self, label: str) -> None:
        known = set(self.config.weight.densities) & set(self.config.force.friction)
        if label not in known:
            raise ConfigError(f"unknown material '{label}'; known materials: {sorted(known)}")

    def _material(
        self, img, target: Detection, given: str | None, warnings: list[str], colourless: bool = False
    ) -> MaterialEstimate:
        if given is not None:
            self._check_material_label(given)
            return MaterialEstimate(label=given, probabilities={given: 1.0}, source="given", confidence=1.0)
        if colourless:
            # the classifier was trained on colour crops: on a grey one it answers with confidence
            # and no basis (the demo bottle came out 'glass'), so its answer is not used
            warnings.append(
                "GRAYSCALE IMAGE: the material classifier needs colour and was not used; planning for the "
                "conservative material (pass --material / material= to plan for the real one)"
            )
            return MaterialEstimate(label="unknown", source="conservative", confidence=0.0)
        if self.material_classifier is None:
            why = self._material_load_note or "no material classifier configured"
            warnings.append(f"material unknown ({why}): planning for the conservative material")
            return MaterialEstimate(label="unknown", source="conservative", confidence=0.0)
        try:
            # estimate() applies the configured object-level fusion; plain classifiers only classify()
            run = getattr(self.material_classifier, "estimate", None) or self.material_classifier.classify
            with self._lock:
                est = run(img, target)
        except (InputError, MaterialError) as exc:  # e.g. a target too small to classify
            warnings.append(f"material classifier could not run ({exc}): planning for the conservative material")
            return MaterialEstimate(label="unknown", source="conservative", confidence=0.0)
        if est.confidence < self.config.material.min_confidence or est.label not in self.config.force.friction:
            warnings.append(
                f"material classifier unsure ({est.label} at {est.confidence:.0%} < "
                f"{self.config.material.min_confidence:.0%}): planning for the conservative material"
            )
            return est.model_copy(update={"source": "conservative"})
        return est

    def _conservative(
        self, category: str, size: ObjectSize, est: MaterialEstimate, imu: ImuReading | None,
        occluded: bool = False,
    ) -> tuple[MaterialEstimate, WeightEstimate, GraspPlan]:
        """Plan for the worst plausible material on both sides: the force that the heaviest /
        most slippery material asks for, capped by the most fragile material's limit."""
        known = sorted(set(self.config.weight.densities) & set(self.config.force.friction))
        if est.probabilities:  # the classifier ranked them: keep the plausible ones
            plausible = [m for m in known if est.probabilities.get(m, 0.0) >= 0.05]
            known = plausible or known
        cap = min(self.planner.force_cap(category, m) for m in known)
        best = None
        for m in known:
            weight = self.weight_model.estimate(category, size, m)
            if occluded:
                weight = plan_for_upper_bound(weight)
            plan = self.planner.plan(category, weight, m, imu, cap_n=cap)
            key = (plan.required_total_normal_n, m)
            if best is None or key > best[0]:
                best = (key, m, weight, plan)
        assert best is not None
        _, m, weight, plan = best
        return est.model_copy(update={"label": m, "source": "conservative"}), weight, plan


class _timed:
    def __init__(self, state: dict, name: str):
        self.state, self.name = state, name

    def __enter__(self):
        self.t = time.perf_counter()

    def __exit__(self, *exc):
        self.state["timings_ms"][self.name] = (time.perf_counter() - self.t) * 1000.0
        return False


def _last_stage(state: dict) -> str:
    """The stage running when a run stopped: the last one timed (a stage is timed even when it raises)."""
    done = [name for name in state["timings_ms"] if name != "model_load"]
    return done[-1] if done else "load"


def _covers_marker_only(det: Detection, marker: MarkerPose) -> bool:
    """A detection no larger than ~2 marker widths centred on the marker is the marker itself
    (COCO models sometimes call a printed square a 'cell phone')."""
    corners = np.asarray(marker.corners_px)
    side = float(np.linalg.norm(corners[0] - corners[1]))
    x0, y0, x1, y1 = det.bbox_xyxy
    cx, cy = marker.center_px
    inside = x0 <= cx <= x1 and y0 <= cy <= y1
    return inside and (x1 - x0) < 2.0 * side and (y1 - y0) < 2.0 * side


def _result(state: dict) -> GraspResult:
    return GraspResult(
        image_size=state.get("image_size", (0, 0)),
        imu=state.get("imu"),
        detections=state.get("detections", []),
        marker=state.get("marker"),
        selection=state.get("selection"),
        target=state.get("target"),
        size=state.get("size"),
        material=state.get("material"),
        weight=state.get("weight"),
        plan=state.get("plan"),
        occlusion=state.get("occlusion"),
        timings_ms=state.get("timings_ms", {}),
        warnings=state.get("warnings", []),
    )


def _load_material_classifier(config: PipelineConfig):
    """The configured or shipped material classifier, or (None, reason) when it is unavailable."""
    try:
        from .material.classifier import MaterialClassifier
    except ImportError as exc:
        return None, f"material classifier not available: {exc}"
    try:
        if config.material.checkpoint is not None:
            return MaterialClassifier.from_checkpoint(config.material.checkpoint, config.material), None
        return MaterialClassifier.default(config.material), None
    except (MissingDependencyError, WeightsFileError, MaterialError) as exc:
        if config.material.checkpoint is not None:
            raise
        return None, str(exc)
