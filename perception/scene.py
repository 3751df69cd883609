"""The scene description (``scene.json``): the contract between perception and the twin.

Frames and units: metres, the robot's WAIST frame (x forward, y left,
z up), quaternions as [w, x, y, z]. Objects stand upright on the table, so each orientation
is a rotation about z; perception emits nothing else and the twin relies on it.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator, model_validator

from .errors import SceneError
from .geometry import yaw_of

Finite = Annotated[float, Field(allow_inf_nan=False)]
PositiveLength = Annotated[float, Field(gt=0.0, le=2.0)]
Vec3 = tuple[Finite, Finite, Finite]
Quat = tuple[float, float, float, float]

#: Largest tilt of an object's z axis from vertical that still counts as upright [rad].
UPRIGHT_TOLERANCE = math.radians(2.0)


class _Strict(BaseModel):
    """Rejects unknown fields, so a typo never passes silently."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class Table(_Strict):
    """The table top: a horizontal rectangle in the WAIST frame."""

    height: float = Field(ge=-0.9, le=0.5, description="z of the top surface [m]")
    center: tuple[Finite, Finite] = Field(description="x, y of the top's centre [m]")
    size: tuple[PositiveLength, PositiveLength] = Field(description="x, y full extents [m]")
    yaw: Finite = Field(default=0.0, description="rotation of the top about z [rad]")


#: The cell's table where nothing says otherwise: perception's placement without a camera
#: pose, the random scenes of the data sets and the evaluation, the RGBD fixtures.
NOMINAL_TABLE = Table(height=-0.12, center=(0.40, 0.10), size=(0.5, 0.8))


class SceneObject(_Strict):
    """One primitive on the table: a box or an upright cylinder."""

    id: str = Field(min_length=1)
    kind: Literal["box", "cylinder"]
    role: Literal["target", "obstacle"]
    size: tuple[PositiveLength, PositiveLength, PositiveLength] | None = Field(
        default=None, description="box full extents x, y, z in the object frame [m]"
    )
    radius: PositiveLength | None = Field(default=None, description="cylinder radius [m]")
    height: PositiveLength | None = Field(default=None, description="cylinder height [m]")
    position: Vec3 = Field(description="centre of the primitive in WAIST [m]")
    quaternion: Quat = Field(default=(1.0, 0.0, 0.0, 0.0), description="[w, x, y, z]")
    residual: float | None = Field(default=None, ge=0.0, description="fit RMS residual [m]")
    confidence: float | None = Field(default=None, ge=0.0, le=1.0)
    fit: Literal["primitive", "envelope"] | None = Field(
        default=None,
        description="how perception made it: a primitive registered to the object's points, "
        "or the envelope around points no primitive fitted",
    )

    @field_validator("quaternion")
    @classmethod
    def _unit_upright(cls, q: Quat) -> Quat:
        norm = math.sqrt(sum(c * c for c in q))
        if not math.isfinite(norm) or norm < 1e-9:
            raise ValueError(f"must be a non-zero quaternion, got {list(q)}")
        w, x, y, z = (c / norm for c in q)
        # Tilt of the object's z axis: its world z component is 1 - 2(x^2 + y^2).
        tilt = math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y))))
        if tilt > UPRIGHT_TOLERANCE:
            raise ValueError(
                f"object must stand upright (a rotation about z); {list(q)} tilts it "
                f"{math.degrees(tilt):.1f} deg"
            )
        return (w, x, y, z)

    @model_validator(mode="after")
    def _shape_fields(self) -> SceneObject:
        if self.kind == "box":
            if self.size is None:
                raise ValueError("a box needs 'size' [x, y, z]")
            if self.radius is not None or self.height is not None:
                raise ValueError("a box takes 'size', not 'radius'/'height'")
        else:
            if self.radius is None or self.height is None:
                raise ValueError("a cylinder needs 'radius' and 'height'")
            if self.size is not None:
                raise ValueError("a cylinder takes 'radius' and 'height', not 'size'")
        return self

    @property
    def yaw(self) -> float:
        """Rotation about the world z axis [rad]."""
        return yaw_of(self.quaternion)

    @property
    def extents(self) -> Vec3:
        """Full extents x, y, z of the primitive's bounding box in its own frame [m]."""
        if self.size is not None:
            return self.size
        assert self.radius is not None and self.height is not None
        return (2 * self.radius, 2 * self.radius, self.height)


class CameraInfo(_Strict):
    """The RGBD camera the scene was seen from, so objects can be projected back."""

    width: int = Field(gt=0)
    height: int = Field(gt=0)
    fx: Finite = Field(gt=0)
    fy: Finite = Field(gt=0)
    cx: Finite = Field(description="principal point [px]; a crop's may lie outside the image")
    cy: Finite
    T_world_camera: list[list[float]] | None = Field(
        default=None, description="4x4 row-major camera pose in WAIST (OpenCV axes) [m]"
    )

    @field_validator("T_world_camera")
    @classmethod
    def _rigid(cls, T: list[list[float]] | None) -> list[list[float]] | None:
        if T is None:
            return None
        m = np.asarray(T, dtype=float)
        if m.shape != (4, 4) or not np.all(np.isfinite(m)):
            raise ValueError("must be a finite 4x4 matrix")
        rot_ok = np.allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3), atol=1e-4)
        if not rot_ok or not np.allclose(m[3], [0, 0, 0, 1]):
            raise ValueError("must be a rigid transform (orthonormal rotation, last row 0 0 0 1)")
        det = float(np.linalg.det(m[:3, :3]))
        if det < 0:
            raise ValueError(f"its rotation is a reflection (determinant {det:.3f}), not a pose")
        return T


class Scene(_Strict):
    """Everything the twin needs to spawn the table scene."""

    version: Literal[1] = 1
    table: Table
    objects: list[SceneObject] = Field(min_length=1)
    camera: CameraInfo | None = None
    source: str | None = Field(default=None, description="where the scene came from")

    @model_validator(mode="after")
    def _one_target_unique_ids(self) -> Scene:
        targets = [o.id for o in self.objects if o.role == "target"]
        if len(targets) != 1:
            raise ValueError(f"exactly one object must have role 'target', found {targets}")
        ids = [o.id for o in self.objects]
        dupes = sorted({i for i in ids if ids.count(i) > 1})
        if dupes:
            raise ValueError(f"object ids must be unique, repeated: {dupes}")
        return self

    @property
    def target(self) -> SceneObject:
        """The one object to reach."""
        return next(o for o in self.objects if o.role == "target")

    def to_json(self) -> str:
        """Normalised JSON text (unit quaternions, no unset optional fields)."""
        return json.dumps(self.model_dump(mode="json", exclude_none=True), indent=2) + "\n"


def format_error(origin: str, err: ValidationError) -> str:
    """One line naming the first offending field and its value."""
    first = err.errors()[0]
    loc = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in first["loc"]).lstrip(".")
    msg = first["msg"].removeprefix("Value error, ")
    where = f"{origin}: {loc}" if loc else origin
    if first["type"] == "extra_forbidden":
        return f"{where}: unknown field"
    value = first.get("input")
    shown = "" if loc == "" or isinstance(value, dict) else f" = {json.dumps(value, default=str)}"
    more = f" (and {len(err.errors()) - 1} more)" if len(err.errors()) > 1 else ""
    return f"{where}{shown}: {msg}{more}"


def scene_from_dict(data: Any, origin: str = "scene") -> Scene:
    """Validate a parsed scene.

    Raises:
        SceneError: one line naming ``origin``, the field and the value.
    """
    try:
        return Scene.model_validate(data)
    except ValidationError as err:
        raise SceneError(format_error(origin, err)) from None


def load_scene(path: Path) -> Scene:
    """Read and validate ``scene.json``.

    Raises:
        SceneError: the file is missing, not JSON, or not a valid scene.
    """
    try:
        text = path.read_text()
    except OSError as err:
        raise SceneError(f"{path}: cannot read: {err.strerror}") from None
    try:
        data = json.loads(text)
    except json.JSONDecodeError as err:
        raise SceneError(f"{path}: not valid JSON: {err.msg} at line {err.lineno}") from None
    return scene_from_dict(data, str(path))
