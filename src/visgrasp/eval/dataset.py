"""The FPV dataset on disk: a folder of images plus `annotations.json`, its writer, reader and COCO export.

The reader validates every field with pydantic and fails with a DatasetError naming the file and
the field (``annotations.json: images[3].objects[0].bbox_xyxy: ...``); docs/fpv_dataset.md shows the format.
"""

from __future__ import annotations

import json
from pathlib import Path, PurePosixPath, PureWindowsPath
from typing import Annotated, Final, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from ..camera import Camera
from ..errors import CalibrationError, DatasetError, ImageError, ImuError, from_validation
from ..images import truncation
from ..records import ImuReading, MaskRLE, reject_booleans

ANNOTATIONS = "annotations.json"
FORMAT: Final = "visgrasp-fpv"
FORMAT_VERSION = "1"

Pos = Annotated[float, Field(gt=0)]


class _M(BaseModel):
    # allow_inf_nan: `weight_g: Infinity` or NaN corners would otherwise pass `gt=0` or score as TP
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    @field_validator("*", mode="before")
    @classmethod
    def _no_booleans(cls, value, info):
        return reject_booleans(cls, info.field_name, value)


def _inside(rel: str) -> str:
    """A path from annotations.json must stay inside the dataset folder: relative, no '..'."""
    posix, win = PurePosixPath(rel), PureWindowsPath(rel)
    if (
        posix.is_absolute()
        or win.is_absolute()
        or win.drive
        or ".." in posix.parts
        or ".." in win.parts
    ):
        raise ValueError(
            f"'{rel}' leaves the dataset folder (give a path relative to it, without '..')"
        )
    if "\x00" in rel:
        raise ValueError("path holds a NUL character")
    return rel


class CameraInfo(_M):
    """Pinhole intrinsics of the images (pixels) and OpenCV distortion coefficients."""

    width: int = Field(gt=0)
    height: int = Field(gt=0)
    fx: Pos
    fy: Pos
    cx: float
    cy: float
    dist: list[float] = Field(default_factory=lambda: [0.0] * 5)

    @model_validator(mode="after")
    def _plausible(self) -> CameraInfo:
        try:
            self.camera()
        except CalibrationError as exc:  # the same checks as every camera, named as this field
            raise ValueError(str(exc)) from None
        return self

    def camera(self) -> Camera:
        return Camera(
            self.fx,
            self.fy,
            self.cx,
            self.cy,
            self.width,
            self.height,
            np.asarray(self.dist, float),
        )

    @classmethod
    def from_camera(cls, cam: Camera) -> CameraInfo:
        return cls(
            width=cam.width,
            height=cam.height,
            fx=cam.fx,
            fy=cam.fy,
            cx=cam.cx,
            cy=cam.cy,
            dist=[float(d) for d in cam.dist],
        )


class MarkerInfo(_M):
    """The glove's ArUco marker: dictionary, id and printed side length (black square, cm)."""

    dictionary: str = "DICT_4X4_50"
    marker_id: int = Field(0, ge=0, le=10**6)
    side_cm: float = Field(2.0, ge=0.1, le=100.0)  # a printed marker, not a speck or a wall


class MarkerTruth(_M):
    """True marker pose in the camera frame (OpenCV: x right, y down, z forward; marker z to camera)."""

    rvec: tuple[float, float, float]
    tvec_cm: tuple[float, float, float]
    corners_px: tuple[tuple[float, float], ...] = Field(min_length=4, max_length=4)


class ObjectAnn(_M):
    """One object in an image: category (COCO name), material, box, optional mask, truths."""

    category: str = Field(min_length=1)
    material: str | None = None
    bbox_xyxy: tuple[float, float, float, float]
    mask_rle: MaskRLE | None = None
    mask_png: str | None = None  # path relative to the dataset folder (never outside it)
    # the object's own w x h: its widest extent across its axis x its extent along it (Table 3)
    size_cm: tuple[Pos, Pos] | None = None
    size_marker_plane_cm: tuple[Pos, Pos] | None = (
        None  # optional: its projection onto the marker plane
    )
    weight_g: Pos | None = None
    is_target: bool = False
    name: str | None = None  # e.g. "plastic bottle A"
    fill_fraction: Annotated[float, Field(ge=0, le=1)] | None = None
    visible_fraction: Annotated[float, Field(ge=0, le=1)] | None = None

    @field_validator("mask_png")
    @classmethod
    def _confined(cls, v):
        return None if v is None else _inside(v)

    @field_validator("bbox_xyxy")
    @classmethod
    def _ordered(cls, b):
        if not all(np.isfinite(b)) or not (b[2] > b[0] and b[3] > b[1]):
            raise ValueError(f"must be finite with x1 > x0 and y1 > y0, got {list(b)}")
        return b

    @property
    def area_cm2(self) -> float | None:
        return None if self.size_cm is None else self.size_cm[0] * self.size_cm[1]


class ImageAnn(_M):
    """One first-person image: file name, size, true marker pose, objects, scene metadata."""

    file: str = Field(min_length=1)
    width: int = Field(gt=0)
    height: int = Field(gt=0)
    marker: MarkerTruth | None = None  # None: no marker visible in this image
    imu: ImuReading | None = None  # the glove's IMU reading at capture time, when known
    objects: list[ObjectAnn] = Field(default_factory=list)
    scene: dict[str, float | int | str | bool | list[float]] = Field(default_factory=dict)

    @field_validator("file")
    @classmethod
    def _confined(cls, v):
        return _inside(v)

    @field_validator("width", "height")
    @classmethod
    def _side(cls, v):
        from ..config import MAX_IMAGE_SIDE_PX

        if v > MAX_IMAGE_SIDE_PX:
            raise ValueError(f"must be at most {MAX_IMAGE_SIDE_PX} px, got {v}")
        return v

    @model_validator(mode="after")
    def _one_target(self) -> ImageAnn:
        n = sum(o.is_target for o in self.objects)
        if n > 1:
            raise ValueError(f"at most one object may have is_target=true, got {n}")
        for i, o in enumerate(self.objects):
            if o.is_target and o.size_cm is None:
                raise ValueError(f"objects[{i}] is the target but has no size_cm")
            if o.mask_rle is not None and (o.mask_rle.height, o.mask_rle.width) != (
                self.height,
                self.width,
            ):
                raise ValueError(
                    f"objects[{i}].mask_rle is {o.mask_rle.height}x{o.mask_rle.width}, image is "
                    f"{self.height}x{self.width}"
                )
        return self

    @property
    def target(self) -> ObjectAnn | None:
        return next((o for o in self.objects if o.is_target), None)

    @property
    def target_index(self) -> int | None:
        return next((i for i, o in enumerate(self.objects) if o.is_target), None)


class FpvAnnotations(_M):
    """The whole `annotations.json` of an FPV set."""

    format: Literal["visgrasp-fpv"] = FORMAT
    version: str = FORMAT_VERSION
    description: str = ""
    camera: CameraInfo
    marker: MarkerInfo = Field(default_factory=MarkerInfo)
    images: list[ImageAnn]

    @model_validator(mode="after")
    def _unique(self) -> FpvAnnotations:
        seen: set[str] = set()
        for i, im in enumerate(self.images):
            if im.file in seen:
                raise ValueError(f"images[{i}].file '{im.file}' appears twice")
            seen.add(im.file)
        return self


class FpvDataset:
    """A validated FPV set: ``root`` folder + its annotations. Images load lazily (BGR uint8)."""

    def __init__(self, root: Path, annotations: FpvAnnotations) -> None:
        self.root = Path(root)
        self.annotations = annotations

    def __len__(self) -> int:
        return len(self.annotations.images)

    def __iter__(self):
        return iter(self.annotations.images)

    def __getitem__(self, i: int) -> ImageAnn:
        return self.annotations.images[i]

    @property
    def camera(self) -> Camera:
        return self.annotations.camera.camera()

    @property
    def marker(self) -> MarkerInfo:
        return self.annotations.marker

    def image_path(self, ann: ImageAnn | int) -> Path:
        ann = self[ann] if isinstance(ann, int) else ann
        p = self.root / ann.file
        if not _within(self.root, p):
            raise DatasetError(f"{p}: image file resolves outside the dataset folder {self.root}")
        return p

    def load_image(self, ann: ImageAnn | int) -> np.ndarray:
        """The image as HxWx3 uint8 BGR; a truncated, unreadable or wrongly sized file is a DatasetError."""
        import cv2

        from ..images import read_image_file

        ann = self[ann] if isinstance(ann, int) else ann
        path = self.image_path(ann)
        try:
            img = read_image_file(path, cv2.IMREAD_COLOR)
        except ImageError as exc:
            raise DatasetError(f"{path}: image file is missing or unreadable ({exc})") from None
        if img.shape[:2] != (ann.height, ann.width):
            raise DatasetError(
                f"{path}: image is {img.shape[1]}x{img.shape[0]} px but annotations.json says "
                f"{ann.width}x{ann.height}"
            )
        return img

    def object_mask(self, ann: ImageAnn, obj: ObjectAnn) -> np.ndarray | None:
        """The object's boolean mask (H, W), from RLE or PNG; None when the set has none."""
        if obj.mask_rle is not None:
            return obj.mask_rle.decode()
        if obj.mask_png is not None:
            import cv2

            from ..images import read_image_file

            p = self.root / obj.mask_png
            if not _within(self.root, p):
                raise DatasetError(
                    f"{p}: mask_png of {ann.file} resolves outside the dataset folder {self.root}"
                )
            try:
                m = read_image_file(p, cv2.IMREAD_GRAYSCALE)
            except ImageError as exc:
                raise DatasetError(
                    f"{p}: mask_png of {ann.file} is missing or unreadable ({exc})"
                ) from None
            if m.shape != (ann.height, ann.width):
                raise DatasetError(
                    f"{p}: mask is {m.shape[1]}x{m.shape[0]}, image {ann.file} is {ann.width}x{ann.height}"
                )
            return m > 127
        return None


def _within(root: Path, p: Path) -> bool:
    """True when ``p`` resolves (symbolic links followed) inside ``root``."""
    try:
        return p.resolve().is_relative_to(root.resolve())
    except (OSError, RuntimeError):
        return False


def load_dataset(root: str | Path, check_images: bool = True) -> FpvDataset:
    """Read and validate ``root/annotations.json``; errors name the file and the field.

    With ``check_images`` every referenced image (and mask PNG) must exist in ``root``.
    """
    root = Path(root)
    path = root / ANNOTATIONS
    if not root.is_dir():
        raise DatasetError(f"{root}: dataset folder not found")
    if not path.is_file():
        raise DatasetError(
            f"{path}: file not found (an FPV set needs {ANNOTATIONS} beside its images)"
        )
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{path}: not valid JSON: {exc}") from None
    # IMU readings first: their errors are ImuErrors raised inside validation, which pydantic
    # does not locate, so each is checked here with its image index
    images = data.get("images") if isinstance(data, dict) else None
    for i, im in enumerate(images if isinstance(images, list) else []):
        if isinstance(im, dict) and im.get("imu") is not None:
            where = f"{path}: field 'images[{i}].imu'" + (
                f" ({im['file']})" if isinstance(im.get("file"), str) else ""
            )
            try:
                ImuReading.parse_input(im["imu"], where)
            except ImuError as exc:
                raise DatasetError(str(exc)) from None
    try:
        ann = FpvAnnotations.model_validate(data)
    except ValidationError as exc:
        raise from_validation(exc, str(path), DatasetError) from None
    for i, im in enumerate(ann.images):
        if (im.width, im.height) != (ann.camera.width, ann.camera.height):
            raise DatasetError(
                f"{path}: field 'images[{i}].width/height': {im.width}x{im.height} differs from the "
                f"camera's {ann.camera.width}x{ann.camera.height}"
            )
        if check_images:
            if not _within(root, root / im.file):
                raise DatasetError(
                    f"{path}: field 'images[{i}].file': '{im.file}' resolves outside {root}"
                )
            if not (root / im.file).is_file():
                raise DatasetError(
                    f"{path}: field 'images[{i}].file': image '{im.file}' not found in {root}"
                )
            cut = truncation((root / im.file).read_bytes())
            if cut is not None:
                raise DatasetError(
                    f"{path}: field 'images[{i}].file': image '{im.file}' is truncated ({cut})"
                )
            for j, o in enumerate(im.objects):
                if o.mask_png is not None and not _within(root, root / o.mask_png):
                    raise DatasetError(
                        f"{path}: field 'images[{i}].objects[{j}].mask_png': '{o.mask_png}' resolves outside {root}"
                    )
                if o.mask_png is not None and not (root / o.mask_png).is_file():
                    raise DatasetError(
                        f"{path}: field 'images[{i}].objects[{j}].mask_png': '{o.mask_png}' not found"
                    )
    return FpvDataset(root, ann)


class DatasetWriter:
    """Writes an FPV set: ``add(image_bgr, ImageAnn-fields)`` per image, then ``close()``."""

    def __init__(
        self,
        root: str | Path,
        camera: Camera,
        marker: MarkerInfo | None = None,
        description: str = "",
        jpeg_quality: int = 90,
    ) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.camera = CameraInfo.from_camera(camera)
        self.marker = marker or MarkerInfo()
        self.description = description
        self.jpeg_quality = int(jpeg_quality)
        self.images: list[ImageAnn] = []

    def add(
        self,
        image_bgr: np.ndarray,
        objects: list[ObjectAnn],
        marker: MarkerTruth | None,
        scene: dict | None = None,
        file: str | None = None,
        imu: ImuReading | None = None,
    ) -> ImageAnn:
        import cv2

        img = np.asarray(image_bgr)
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise DatasetError(
                f"image must be HxWx3 uint8 BGR, got shape {img.shape} dtype {img.dtype}"
            )
        file = file or f"{len(self.images):06d}.jpg"
        ok = cv2.imwrite(str(self.root / file), img, [cv2.IMWRITE_JPEG_QUALITY, self.jpeg_quality])
        if not ok:
            raise DatasetError(f"{self.root / file}: cannot write image")
        ann = ImageAnn(
            file=file,
            width=img.shape[1],
            height=img.shape[0],
            marker=marker,
            imu=imu,
            objects=objects,
            scene=scene or {},
        )
        self.images.append(ann)
        return ann

    def annotations(self) -> FpvAnnotations:
        return FpvAnnotations(
            camera=self.camera, marker=self.marker, images=self.images, description=self.description
        )

    def close(self) -> Path:
        path = self.root / ANNOTATIONS
        path.write_text(
            self.annotations().model_dump_json(indent=1, exclude_none=True), encoding="utf-8"
        )
        return path


def to_coco(ds: FpvDataset) -> dict:
    """COCO-style detection dict (images, annotations with bbox xywh and uncompressed RLE, categories)."""
    cats = sorted({o.category for im in ds for o in im.objects})
    cat_id = {c: i + 1 for i, c in enumerate(cats)}
    images: list[dict] = []
    anns: list[dict] = []
    for i, im in enumerate(ds):
        images.append({"id": i + 1, "file_name": im.file, "width": im.width, "height": im.height})
        for o in im.objects:
            x0, y0, x1, y1 = o.bbox_xyxy
            a = {
                "id": len(anns) + 1,
                "image_id": i + 1,
                "category_id": cat_id[o.category],
                "bbox": [x0, y0, x1 - x0, y1 - y0],
                "area": (x1 - x0) * (y1 - y0),
                "iscrowd": 0,
                "attributes": {
                    "material": o.material,
                    "is_target": o.is_target,
                    "size_cm": list(o.size_cm) if o.size_cm else None,
                    "weight_g": o.weight_g,
                },
            }
            m = ds.object_mask(im, o)
            if m is not None:
                rle = MaskRLE.encode(m)
                a["segmentation"] = {"size": [rle.height, rle.width], "counts": rle.counts}
                a["area"] = rle.area()
            anns.append(a)
    return {
        "info": {"description": ds.annotations.description or "visgrasp FPV set", "format": FORMAT},
        "images": images,
        "annotations": anns,
        "categories": [{"id": cat_id[c], "name": c} for c in cats],
    }
