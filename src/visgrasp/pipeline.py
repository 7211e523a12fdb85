"""The pipeline: image + IMU -> marker -> detections -> target -> size -> material -> weight ->
grasp plan (`STAGES`), with per-stage timings and warnings, as one call (`run`) or stage by stage.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, cast

import numpy as np
from pydantic import ValidationError

from .camera import Camera
from .config import PipelineConfig
from .detect.detector import Detector, build_detector
from .detect.marker import MarkerDetector, locate_marker
from .detect.multipass import detect_with_marker, wrap_for_config
from .detect.occlusion import assess_occlusion, occlusion_warning, plan_for_upper_bound, widen_size
from .detect.sizing import ArucoSizer, segment_target, size_warnings
from .detect.target import TargetSelector, drop_marker_only, target_rank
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
from .physics.conservative import (
    CONSERVATIVE_NOTE,
    cap_set_aside_note,
    conservative_choice,
    conservative_note,
    plan_conservative,
)
from .physics.force import ForcePlanner
from .physics.weight import WeightModel
from .records import (
    Detection,
    GraspPlan,
    GraspResult,
    ImuCalibration,
    ImuReading,
    ImuWindow,
    MarkerPose,
    MaterialEstimate,
    ObjectSize,
    TargetSelection,
    WeightEstimate,
)

# The stages in the order `step_through` runs them (the marker first: it is 20x cheaper than the
# detector and a frame without the glove's marker cannot give a grasp), each timed under its name.
STAGES = ("marker", "detect", "target", "size", "material", "weight", "plan")


class Pipeline:
    """Composes the stages. Every stage can be replaced by an object with the same method.

    Thread safety: `run` and `step_through` may be called from several threads on one Pipeline.
    The stages that hold mutable state (the cv2.dnn detector net, the ArUco detector, the
    material classifier, a lazily built detector) run under one lock per Pipeline; the rest of a
    run (GrabCut, sizing, weight, planning) works on per-call data. Replacement stages are called
    under the same lock, so they need not be thread-safe themselves. The material classifier runs
    in a worker thread of the Pipeline beside the size stage (`material_beside_size`), under that
    lock too. For parallel throughput use one Pipeline per thread.

    >>> from visgrasp.detect.detector import GivenBoxesDetector
    >>> pipe = Pipeline(detector=GivenBoxesDetector([]), load_default_material_classifier=False)
    >>> pipe.run(np.zeros((720, 1280, 3), np.uint8))  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    visgrasp.errors.NoMarkerError: no ArUco marker of DICT_4X4_50 found in the image (is the ...)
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
        marker_detector: MarkerDetector | None = None,
        target_selector: TargetSelector | None = None,
    ):
        self.config = config or PipelineConfig()
        self.camera = Camera.from_config(self.config.camera)
        self._detector = detector
        # one object per stage; a sizer passed in that also finds the marker and picks the target
        # (an ArucoSizer, or a replacement with its methods) serves those stages too
        self.sizer = sizer or ArucoSizer(self.config.aruco, self.camera, self.config.sizing)
        if marker_detector is None:
            if sizer is not None and hasattr(sizer, "detect_marker"):
                marker_detector = sizer
            else:
                marker_detector = MarkerDetector(self.config.aruco, self.camera)
        if target_selector is None:
            if sizer is not None and hasattr(sizer, "select_target"):
                # duck-typed: a replacement sizer needs only the method, not the class
                target_selector = cast(TargetSelector, sizer)
            else:
                target_selector = TargetSelector(self.config.aruco)
        self.marker_detector, self.target_selector = marker_detector, target_selector
        self.weight_model = weight_model or WeightModel(self.config.weight)
        self.planner = planner or ForcePlanner(self.config.force)
        # an ImuCalibration (or the path of its JSON file) for raw IMU windows; None: uncalibrated
        if imu_calibration is not None and not isinstance(imu_calibration, ImuCalibration):
            imu_calibration = ImuCalibration.from_file(imu_calibration)
        self.imu_calibration = imu_calibration
        self._material_classifier = material_classifier
        self._lock = threading.RLock()  # guards the stateful stages (see the class docstring)
        self._material_load_note: str | None = None
        self._material_pool: Any = None  # the worker beside the size stage, made on first use
        self._material_loader: threading.Thread | None = None
        self._detector_loader: threading.Thread | None = None
        self._detector_error: BaseException | None = None
        if detector is None and load_in_background:
            # the cv2.dnn graph load and its first forward pass run in C++ without the GIL: they
            # overlap the imports and the marker search (docs/benchmarks.md, cold start)
            self._detector_loader = threading.Thread(
                target=self._load_detector, daemon=True, name="visgrasp-detector-load"
            )
            self._detector_loader.start()
        if load_in_background and self.prefetch_imports:
            threading.Thread(
                target=_prefetch,
                args=(self.prefetch_imports,),
                daemon=True,
                name="visgrasp-prefetch",
            ).start()
        if material_classifier is None and load_default_material_classifier:
            if load_in_background and self.config.material.checkpoint is None:
                # the classifier's load (ONNX Runtime's session, or torch's import) overlaps the
                # marker, detector and sizing work (OpenCV releases the GIL); `visgrasp run` uses
                # it (docs/benchmarks.md, cold start). Only the shipped weights load this way:
                # their failures are notes, never errors to raise later.
                self._material_loader = threading.Thread(
                    target=self._load_material_in_background, name="visgrasp-material-load"
                )
                self._material_loader.start()
            else:
                self._load_material()

    # Modules a run imports late that a background load imports ahead (docs/benchmarks.md, cold
    # start): scipy.special (the quantile planner's normal CDF) is one of a cold run's largest
    # imports, and the main thread's OpenCV work before the plan stage releases the GIL for it.
    prefetch_imports: tuple[str, ...] = ("scipy.special",)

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

    @property
    def material_load_note(self) -> str | None:
        """Why the shipped material classifier is not available (None when it is, or when it
        was not asked for)."""
        _ = self.material_classifier  # a background load finishes first
        return self._material_load_note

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
                self._detector = wrap_for_config(
                    build_detector(self.config.detector), self.config.detector
                )
            return self._detector

    # ------------------------------------------------------------------------------------ run
    def run(
        self,
        image: np.ndarray | str | Path,
        imu: ImuReading | None = None,
        material: str | None = None,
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
        self,
        image: np.ndarray | str | Path,
        imu: ImuReading | None = None,
        material: str | None = None,
    ) -> Iterator[tuple[str, Any]]:
        """Yield (stage name, record) after each stage of `STAGES`, then ("result", GraspResult)."""
        imu = self._imu_reading(imu)
        if material is not None and not isinstance(material, str):
            raise ConfigError(
                f"material must be a name such as 'glass', got {type(material).__name__}"
            )
        run = _Run(imu=imu, given_material=material)
        state = run.state
        t0 = time.perf_counter()
        try:
            self._load(run, image)
            state["timings_ms"]["load"] = (time.perf_counter() - t0) * 1000.0
            for name in STAGES:
                self._set_up(name, state)
                with _timed(state, name):
                    record = getattr(self, f"_{name}_stage")(run)
                yield name, record
        except VisgraspError as exc:
            exc.partial = _result(state)  # type: ignore[attr-defined]
            raise
        except ValidationError as exc:
            # a stage built a record its own checks refuse (e.g. a weight that overflowed): no
            # plan rather than a wrong one, and one line naming the field
            err = from_validation(
                exc,
                f"pipeline stage '{_last_stage(state)}' produced an invalid record",
                PlanningError,
            )
            err.partial = _result(state)  # type: ignore[attr-defined]
            raise err from None
        state["timings_ms"]["total"] = (time.perf_counter() - t0) * 1000.0 - state[
            "timings_ms"
        ].get("model_load", 0.0)
        yield "result", _result(state)

    # ------------------------------------------------------------------------------ stages
    # Each maps the records so far (in `run.state`) to its own record; the decisions are the
    # stage modules' and their config's.

    def _imu_reading(self, imu: Any) -> ImuReading | None:
        if isinstance(imu, dict) and "samples" in imu:  # a short raw window: fuse it (EKF)
            imu = ImuWindow.parse(imu)
        if isinstance(imu, ImuWindow):
            from .physics.imu import orientation_from_window

            imu = orientation_from_window(imu, self.imu_calibration)
        if imu is not None and not isinstance(imu, ImuReading):
            if not isinstance(imu, dict):
                raise ImuError(
                    f"IMU reading must be an ImuReading or a dict, got {type(imu).__name__}"
                )
            imu = ImuReading.parse_input(imu, "IMU reading")
        return imu

    def _load(self, run: _Run, image: np.ndarray | str | Path) -> None:
        img, notes = load_image(image)
        run.warnings.extend(notes)
        run.image, run.colourless = img, is_colourless(img)
        h, w = img.shape[:2]
        run.state["image_size"] = (w, h)
        run.camera = self.camera_for(w, h, run.warnings)

    def _set_up(self, stage: str, state: dict) -> None:
        """What a stage needs built on first use, timed apart from the frame (`model_load`)."""
        if stage == "detect":
            t_setup = time.perf_counter()
            self.detector  # noqa: B018 - built on first use
            setup_ms = (time.perf_counter() - t_setup) * 1000.0
            if setup_ms > 1.0:
                state["timings_ms"]["model_load"] = setup_ms

    def _marker_stage(self, run: _Run) -> MarkerPose:
        with self._lock:
            img, cam = run.frame()
            marker = self.find_marker(img, run.imu, cam)
            run.state["marker"] = marker
            run.warnings.extend(self.marker_detector.marker_warnings(marker))
        return marker

    def _detect_stage(self, run: _Run) -> list[Detection]:
        marker = run.state["marker"]
        rank = self._target_rank(marker)
        with self._lock:  # cv2.dnn nets are not re-entrant
            dets = detect_with_marker(self.detector, run.frame()[0], marker.corners_px, rank)
        dets = drop_marker_only(dets, marker, self.config.aruco)
        run.state["detections"] = dets
        return dets

    def _target_rank(self, marker: MarkerPose):
        """The target stage's rule as a rank of detections, for a detector that spares work on
        boxes that cannot be the target; None (no sparing) unless the selector is Eq. 4-5's own
        (`TargetSelector` or `ArucoSizer`, select_target not overridden)."""
        sel = self.target_selector
        rule = getattr(type(sel), "select_target", None)
        if rule not in (TargetSelector.select_target, ArucoSizer.select_target):
            return None
        return target_rank(marker, sel.config, self.config.aruco)

    def _target_stage(self, run: _Run) -> TargetSelection:
        dets, marker = run.state["detections"], run.state["marker"]
        sel: TargetSelection = self.target_selector.select_target(dets, marker)
        run.state["selection"], run.state["target"] = sel, sel.target
        occ = assess_occlusion(
            sel.index, dets, run.state["image_size"], self.config.detector.occlusion
        )
        run.state["occlusion"] = occ
        if (note := occlusion_warning(occ, dets)) is not None:
            run.warnings.append(note)
        return sel

    def _size_stage(self, run: _Run) -> ObjectSize:
        target, marker = run.state["target"], run.state["marker"]
        img, cam = run.frame()
        run.material_job = self._start_material(run)
        mask = segment_target(img, target, self.config.sizing, run.colourless, run.warnings)
        size: ObjectSize = self.sizer.measure(target, marker, mask=mask, camera=cam)
        # occluded: the measured size is a lower bound
        size = widen_size(size, run.state["occlusion"], self.config.detector.occlusion)
        run.state["size"] = size
        run.warnings.extend(size_warnings(size, self.config.sizing))
        return size

    def _material_stage(self, run: _Run) -> MaterialEstimate:
        job, run.material_job = run.material_job, None
        if job is not None:  # classified beside the size stage: its result and notes, in order
            mat, notes = job.result()
            run.warnings.extend(notes)
        else:
            mat = self._material(
                run.frame()[0],
                run.state["target"],
                run.given_material,
                run.warnings,
                run.colourless,
            )
        run.state["material"] = mat
        return mat

    # The material classifier needs the frame and the target only, so it runs in a worker thread
    # beside the size stage (GrabCut and ONNX Runtime release the GIL; on 2 cores each has one);
    # the material stage then waits for it (docs/benchmarks.md, levers). False: one after the other.
    material_beside_size: bool = True

    def _start_material(self, run: _Run) -> Any:
        if not self.material_beside_size or run.given_material is not None or run.colourless:
            return None  # nothing to classify, or asked not to
        if self._material_classifier is None and self._material_loader is None:
            return None  # no classifier: the material stage's note, without a thread
        with self._lock:
            if self._material_pool is None:
                from concurrent.futures import ThreadPoolExecutor

                self._material_pool = ThreadPoolExecutor(
                    max_workers=1, thread_name_prefix="visgrasp-material"
                )
        img, target = run.frame()[0], run.state["target"]

        def classify() -> tuple[MaterialEstimate, list[str]]:
            notes: list[str] = []
            return self._material(img, target, None, notes, False), notes

        return self._material_pool.submit(classify)

    def _weight_stage(self, run: _Run) -> WeightEstimate:
        mat, weight, run.plan = self._weigh(
            run.state["target"].category,
            run.state["size"],
            run.state["material"],
            run.imu,
            run.state["occlusion"].occluded,
            run.warnings,
        )
        run.state["material"] = mat
        run.state["weight"] = weight
        return weight

    def _plan_stage(self, run: _Run) -> GraspPlan:
        plan = self._plan_weighed(
            run.state["target"].category,
            run.state["size"],
            run.state["material"],
            run.state["weight"],
            run.imu,
            run.state["occlusion"].occluded,
            run.plan,
            run.warnings,
        )
        run.state["plan"] = plan
        return plan

    def plan_for(
        self,
        category: str,
        size: ObjectSize,
        material: MaterialEstimate,
        imu: ImuReading | None,
        occluded: bool = False,
    ) -> tuple[MaterialEstimate, WeightEstimate, GraspPlan, list[str]]:
        """The weight and plan stages on a given size and material (the stream's fused estimates),
        with the same policy as `run`: (material, weight, plan, warnings)."""
        warnings: list[str] = []
        mat, weight, plan = self._weigh(category, size, material, imu, occluded, warnings)
        plan = self._plan_weighed(category, size, mat, weight, imu, occluded, plan, warnings)
        return mat, weight, plan, warnings

    def _weigh(
        self,
        category: str,
        size: ObjectSize,
        mat: MaterialEstimate,
        imu: ImuReading | None,
        occluded: bool,
        warnings: list[str],
    ) -> tuple[MaterialEstimate, WeightEstimate, GraspPlan | None]:
        """The weight stage's policy: (material, weight, the plan when the conservative
        safety-factor path has already made one)."""
        adjust = plan_for_upper_bound if occluded else None
        plan: GraspPlan | None = None
        models = (category, size, mat, imu, self.weight_model, self.planner)
        kw: dict[str, Any] = dict(materials=self._known_materials(), adjust_weight=adjust)
        if mat.source == "conservative" and self.config.force.planning == "quantile":
            # the plan stage's quantile planner makes its own plan for the worst material: only
            # the material, its weight and the cap are needed here, not a plan per material
            mat, weight, cap_n = conservative_choice(*models, **kw)
            warnings.append(conservative_note(mat, None, cap_n))
        elif mat.source == "conservative":
            mat, weight, plan = plan_conservative(*models, **kw)
            warnings.append(conservative_note(mat, plan))
        else:
            weight = self.weight_model.estimate(category, size, mat.label)
            if adjust is not None:
                weight = adjust(weight)
        warnings.extend(weight.assumptions)
        return mat, weight, plan

    def _plan_weighed(
        self,
        category: str,
        size: ObjectSize,
        mat: MaterialEstimate,
        weight: WeightEstimate,
        imu: ImuReading | None,
        occluded: bool,
        made: GraspPlan | None,
        warnings: list[str],
    ) -> GraspPlan:
        """The plan stage's policy, given the weight stage's output."""
        if self.config.force.planning == "quantile":  # Monte Carlo over size, material, fill, mu
            from .physics.uncertainty import CAP_SET_ASIDE_NOTE, UncertaintyPlanner

            uplanner = UncertaintyPlanner(self.planner, self.weight_model)
            plan = uplanner.plan(category, size, mat, imu)
            if mat.source == "conservative" and (plan.planning_note or "").startswith(
                CAP_SET_ASIDE_NOTE
            ):  # the weight stage's note named a cap that the plan no longer keeps
                warnings[:] = [
                    cap_set_aside_note(mat) if w.startswith(CONSERVATIVE_NOTE) else w
                    for w in warnings
                ]
            warnings.extend(uplanner.warnings(plan))
        else:
            if made is not None:  # planned with the weight (the conservative material)
                plan = made
            else:
                plan = self.planner.plan(category, weight, mat.label, imu)
            warnings.extend(self.planner.plan_warnings(plan))
        if occluded:
            plan = plan.model_copy(update={"target_occluded": True})
        if imu is None:
            warnings.append(
                "no IMU reading: glove orientation unknown, planned for the worst orientation"
            )
        return plan

    # ------------------------------------------------------------------------------ helpers
    # The marker is first looked for on the frame downscaled by this factor, then read at full
    # resolution in the region found (the same corners as a full-frame search, at a fraction of
    # its cost: docs/benchmarks.md); None searches the full frame only.
    marker_coarse_scale: float | None = 0.5

    def find_marker(
        self,
        img: np.ndarray,
        imu: ImuReading | None,
        camera: Camera,
        roi: tuple[int, int, int, int] | None = None,
        finder: Any | None = None,
    ) -> MarkerPose:
        """The glove's marker in `img` (colour or grey) seen by `camera`, searched coarse-to-fine
        (`marker_coarse_scale`), in `roi` (x0, y0, x1, y1) first when given. ``finder`` replaces
        this pipeline's marker detector (a caller's own, e.g. a second thread's); without one the
        search holds this pipeline's lock, as the marker stage does."""
        if finder is not None:
            return locate_marker(finder, img, imu, camera, self.marker_coarse_scale, roi)
        with self._lock:
            return locate_marker(
                self.marker_detector, img, imu, camera, self.marker_coarse_scale, roi
            )

    def _detect_marker(
        self,
        img: np.ndarray,
        imu: ImuReading | None,
        camera: Camera,
        roi: tuple[int, int, int, int] | None = None,
        sizer: Any | None = None,
    ) -> MarkerPose:
        # the old private name (tests and a user's old code): `find_marker`
        return self.find_marker(img, imu, camera, roi, finder=sizer)

    def camera_for(self, width: int, height: int, warnings: list[str] | None = None) -> Camera:
        """The camera for a `width` x `height` image: the configured one, or its intrinsics
        rescaled when `camera.scale_to_image` allows it (a note appended to ``warnings``);
        ConfigError otherwise."""
        return self._camera_for(width, height, [] if warnings is None else warnings)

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

    def _known_materials(self) -> list[str]:
        return sorted(self.config.known_materials())  # sorted: the order the planner ties by

    def _check_material_label(self, label: str) -> None:
        known = set(self._known_materials())
        if label not in known:
            raise ConfigError(f"unknown material '{label}'; known materials: {sorted(known)}")

    def _material(
        self,
        img,
        target: Detection,
        given: str | None,
        warnings: list[str],
        colourless: bool = False,
    ) -> MaterialEstimate:
        if given is not None:
            self._check_material_label(given)
            return MaterialEstimate(
                label=given, probabilities={given: 1.0}, source="given", confidence=1.0
            )
        if colourless:
            # the classifier was trained on colour crops: on a grey one it answers with confidence
            # and no basis (the demo bottle came out 'glass'), so its answer is not used
            warnings.append(
                "GRAYSCALE IMAGE: the material classifier needs colour and was not used; planning for the "
                "conservative material (pass --material / material= to plan for the real one)"
            )
            return MaterialEstimate(label="unknown", source="conservative", confidence=0.0)
        if self.material_classifier is None:
            why = self.material_load_note or "no material classifier configured"
            warnings.append(f"material unknown ({why}): planning for the conservative material")
            return MaterialEstimate(label="unknown", source="conservative", confidence=0.0)
        try:
            # estimate() applies the configured object-level fusion; plain classifiers only classify()
            run = (
                getattr(self.material_classifier, "estimate", None)
                or self.material_classifier.classify
            )
            with self._lock:
                est = run(img, target)
        except (InputError, MaterialError) as exc:  # e.g. a target too small to classify
            warnings.append(
                f"material classifier could not run ({exc}): planning for the conservative material"
            )
            return MaterialEstimate(label="unknown", source="conservative", confidence=0.0)
        return self.material_policy(est, warnings)

    def material_policy(
        self, est: MaterialEstimate, warnings: list[str] | None = None
    ) -> MaterialEstimate:
        """The classifier's estimate as the plan takes it: as it is when confident
        (`MaterialConfig.is_confident`) in a material with a friction coefficient, else marked
        for the conservative material (with a note in ``warnings``)."""
        mcfg = self.config.material
        if not mcfg.is_confident(est) or est.label not in self.config.force.friction:
            if warnings is not None:
                warnings.append(mcfg.unsure_note(est))
            return est.model_copy(update={"source": "conservative"})
        return est

    def plan_conservative(
        self,
        category: str,
        size: ObjectSize,
        est: MaterialEstimate,
        imu: ImuReading | None,
        occluded: bool = False,
    ) -> tuple[MaterialEstimate, WeightEstimate, GraspPlan]:
        """The plan for an unknown material (`physics.conservative.plan_conservative`) with this
        pipeline's models and materials; an occluded target is planned for its upper weight."""
        return plan_conservative(
            category,
            size,
            est,
            imu,
            self.weight_model,
            self.planner,
            materials=self._known_materials(),
            adjust_weight=plan_for_upper_bound if occluded else None,
        )


class _Run:
    """One call's inputs and the records so far (`state`, read by `_result`)."""

    def __init__(self, imu: ImuReading | None, given_material: str | None) -> None:
        self.imu, self.given_material = imu, given_material
        self.state: dict[str, Any] = {"imu": imu, "timings_ms": {}, "warnings": []}
        self.warnings: list[str] = self.state["warnings"]
        self.image: np.ndarray | None = None
        self.colourless = False
        self.camera: Camera | None = None
        self.plan: GraspPlan | None = None  # planned with the weight (the conservative material)
        self.material_job: Any = None  # the material classified beside the size stage (a Future)

    def frame(self) -> tuple[np.ndarray, Camera]:
        """The loaded image and its camera (every stage runs after `Pipeline._load`)."""
        if self.image is None or self.camera is None:
            raise VisgraspError("a pipeline stage ran before the image was loaded")
        return self.image, self.camera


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


def _prefetch(modules: tuple[str, ...]) -> None:
    import importlib

    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError:  # the stage that needs it raises its own error when it runs
            pass


def _load_material_classifier(config: PipelineConfig):
    """The configured or shipped material classifier, or (None, reason) when it is unavailable."""
    try:
        from .material.classifier import MaterialClassifier
    except ImportError as exc:
        return None, f"material classifier not available: {exc}"
    try:
        if config.material.checkpoint is not None:
            return MaterialClassifier.from_checkpoint(
                config.material.checkpoint, config.material
            ), None
        return MaterialClassifier.default(config.material), None
    except (MissingDependencyError, WeightsFileError, MaterialError) as exc:
        if config.material.checkpoint is not None:
            raise
        return None, str(exc)
