"""Camera models, the default three-camera rig, depth-buffer conversion and depth noise.

Conventions: a camera frame is OpenCV's (x right, y down, z forward, metres), pixel
centres at integer coordinates. ``world_from_camera`` is the 4x4 pose of that frame in
the world (z up). Only numpy and pydantic are imported here.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from subta.errors import Problem, UserError

__all__ = [
    "CameraModel",
    "DepthNoise",
    "default_rig",
    "look_at",
    "depth_from_buffer",
    "buffer_from_depth",
    "add_depth_noise",
    "load_calibration",
    "save_calibration",
]


class CameraModel(BaseModel):
    """One pinhole camera: intrinsics (fx, fy, cx, cy, or a horizontal field of view), resolution,
    extrinsics (eye/target/up or a 4x4 world-from-camera matrix) and frame rate."""

    model_config = ConfigDict(extra="forbid")
    name: str = Field("cam", description="Camera name (used in logs and images).")
    width: int = Field(640, ge=16, le=8192, description="Image width in pixels.")
    height: int = Field(480, ge=16, le=8192, description="Image height in pixels.")
    fx: float | None = Field(None, gt=0, description="Focal length x in pixels (default: from fov_deg).")
    fy: float | None = Field(None, gt=0, description="Focal length y in pixels (default: fx).")
    cx: float | None = Field(None, description="Principal point x in pixels, OpenCV convention (default: centre).")
    cy: float | None = Field(None, description="Principal point y in pixels, OpenCV convention (default: centre).")
    fov_deg: float = Field(60.0, gt=1, lt=179, description="Horizontal field of view, used when fx is not given.")
    distortion: list[float] = Field(default_factory=list,
                                    description="OpenCV distortion coefficients (k1 k2 p1 p2 [k3...]); "
                                                "empty = none (simulated cameras are distortion free).")
    eye_m: tuple[float, float, float] | None = Field(None, description="Camera position in the world.")
    target_m: tuple[float, float, float] | None = Field(None, description="World point the optical axis goes through.")
    up: tuple[float, float, float] = Field((0.0, 0.0, 1.0), description="World direction that appears up in the image.")
    world_from_camera: list[list[float]] | None = Field(
        None, description="4x4 pose of the camera frame (x right, y down, z forward) in the world; "
                          "alternative to eye_m/target_m.")
    rate_hz: float = Field(30.0, gt=0, description="Frame rate; a simulated camera renders on the ticks it is due.")
    near_m: float = Field(0.1, gt=0, description="Near clip plane of the simulated render (m).")
    far_m: float = Field(3.0, gt=0, description="Far clip plane of the simulated render (m).")
    depth_min_m: float = Field(0.15, ge=0, description="Depth below this reads as invalid (0).")
    depth_max_m: float = Field(2.5, gt=0, description="Depth beyond this reads as invalid (0).")

    @model_validator(mode="after")
    def _check(self) -> CameraModel:
        if self.world_from_camera is None and (self.eye_m is None or self.target_m is None):
            raise ValueError("give either eye_m and target_m, or world_from_camera")
        if self.world_from_camera is not None:
            m = np.asarray(self.world_from_camera, dtype=float)
            if m.shape != (4, 4) or not np.all(np.isfinite(m)):
                raise ValueError("world_from_camera must be a finite 4x4 matrix")
            r = m[:3, :3]
            if np.abs(r.T @ r - np.eye(3)).max() > 1e-3 or np.linalg.det(r) < 0:
                raise ValueError("world_from_camera's rotation is not a rotation matrix")
        elif np.linalg.norm(np.subtract(self.target_m, self.eye_m)) < 1e-6:
            raise ValueError("eye_m and target_m coincide")
        if self.far_m <= self.near_m:
            raise ValueError("far_m must exceed near_m")
        return self

    # --- derived -----------------------------------------------------------------------
    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the usual name
        fx = self.fx if self.fx is not None else (self.width / 2) / math.tan(math.radians(self.fov_deg) / 2)
        fy = self.fy if self.fy is not None else fx
        cx = self.cx if self.cx is not None else (self.width - 1) / 2
        cy = self.cy if self.cy is not None else (self.height - 1) / 2
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    @property
    def dist(self) -> np.ndarray:
        return np.asarray(self.distortion, dtype=float) if self.distortion else np.zeros(5)

    @property
    def T_wc(self) -> np.ndarray:  # noqa: N802
        """World-from-camera 4x4."""
        if self.world_from_camera is not None:
            return np.asarray(self.world_from_camera, dtype=float)
        return look_at(self.eye_m, self.target_m, self.up)

    def gl_view(self) -> list[float]:
        """pybullet view matrix (column-major): world -> OpenGL camera (y up, looking along -z)."""
        flip = np.diag([1.0, -1.0, -1.0, 1.0])
        return (flip @ np.linalg.inv(self.T_wc)).flatten(order="F").tolist()

    def gl_projection(self, pixel_offset: tuple[float, float] = (0.5, 0.5)) -> list[float]:
        """pybullet projection matrix (column-major) reproducing K exactly.

        ``pixel_offset``: where the renderer samples pixel (0, 0) relative to OpenCV's pixel centre
        convention. OpenGL (EGL) samples at pixel centres: (0.5, 0.5). pybullet's TinyRenderer samples
        at integer window coordinates with rows counted from the bottom: (0, 1) (measured: without it
        rendered marker corners sit (+0.5, -0.5) px off the projection of the true pose).
        """
        k, w, h, n, f = self.K, self.width, self.height, self.near_m, self.far_m
        cxg, cyg = k[0, 2] + pixel_offset[0], k[1, 2] + pixel_offset[1]
        proj = np.array([
            [2 * k[0, 0] / w, 0.0, 1 - 2 * cxg / w, 0.0],
            [0.0, 2 * k[1, 1] / h, 2 * cyg / h - 1, 0.0],
            [0.0, 0.0, -(f + n) / (f - n), -2 * f * n / (f - n)],
            [0.0, 0.0, -1.0, 0.0],
        ])
        return proj.flatten(order="F").tolist()

    def rays(self, stride: int = 1) -> np.ndarray:
        """(h/stride, w/stride, 3) camera-frame rays with z = 1, for back-projection."""
        k = self.K
        u = np.arange(0, self.width, stride, dtype=float)
        v = np.arange(0, self.height, stride, dtype=float)
        uu, vv = np.meshgrid(u, v)
        return np.stack([(uu - k[0, 2]) / k[0, 0], (vv - k[1, 2]) / k[1, 1], np.ones_like(uu)], axis=-1)

    def project(self, pts_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates (N, 2) and camera depth (N,) of world points (no distortion)."""
        t = np.linalg.inv(self.T_wc)
        pc = pts_world @ t[:3, :3].T + t[:3, 3]
        z = pc[:, 2]
        k = self.K
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([k[0, 0] * pc[:, 0] / z + k[0, 2], k[1, 1] * pc[:, 1] / z + k[1, 2]], axis=1)
        return uv, z


def look_at(eye: Any, target: Any, up: Any = (0.0, 0.0, 1.0)) -> np.ndarray:
    """World-from-camera 4x4 of an OpenCV camera at ``eye`` looking at ``target``."""
    eye, target, up = (np.asarray(v, dtype=float) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:  # looking along up: pick any right direction
        x = np.cross(z, [0.0, 1.0, 0.0] if abs(z[1]) < 0.9 else [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = x, y, z, eye
    return t


def default_rig(width: int = 848, height: int = 480, fov_deg: float = 62.0, rate_hz: float = 30.0) -> list[CameraModel]:
    """Three cameras around the table like the paper's D435 setup: two at the far corners looking
    across the pick band and the assembly area, one above the robots' side looking down."""
    common = {"width": width, "height": height, "fov_deg": fov_deg, "rate_hz": rate_hz}
    return [
        CameraModel(name="left", eye_m=(-0.55, 0.90, 0.55), target_m=(0.05, 0.42, 0.0), **common),
        CameraModel(name="right", eye_m=(0.55, 0.90, 0.55), target_m=(-0.05, 0.42, 0.0), **common),
        CameraModel(name="top", eye_m=(0.0, 0.20, 0.80), target_m=(0.0, 0.48, 0.0), **common),
    ]


# --- depth buffer ------------------------------------------------------------------------
def depth_from_buffer(buf: np.ndarray, near: float, far: float) -> np.ndarray:
    """Metric depth (distance along the optical axis) from an OpenGL depth buffer in [0, 1]."""
    buf = np.asarray(buf, dtype=np.float64)
    return (far * near) / (far - (far - near) * buf)


def buffer_from_depth(z: np.ndarray, near: float, far: float) -> np.ndarray:
    """Inverse of :func:`depth_from_buffer`."""
    z = np.asarray(z, dtype=np.float64)
    return (far - far * near / z) / (far - near)


class DepthNoise(BaseModel):
    """Stereo depth noise like an Intel RealSense D435: sd = z^2 * subpixel / (f * baseline),
    invalid pixels at depth edges, random dropouts and the 1 mm depth unit."""

    model_config = ConfigDict(extra="forbid")
    enabled: bool = Field(True, description="Add noise to simulated depth.")
    baseline_m: float = Field(0.050, gt=0, description="Stereo baseline (D435: 50 mm).")
    subpixel: float = Field(0.08, ge=0, description="Disparity noise in pixels (D435: ~0.08).")
    focal_px: float = Field(430.0, gt=0, description="Focal length of the depth imager in pixels "
                                                     "(D435 at 848x480: ~430).")
    edge_jump_m: float = Field(0.02, ge=0, description="A pixel whose 4-neighbours differ by more than this is an edge.")
    edge_dropout: float = Field(0.5, ge=0, le=1, description="Chance that an edge pixel reads invalid (0).")
    dropout: float = Field(0.002, ge=0, le=1, description="Chance that any pixel reads invalid.")
    unit_m: float = Field(0.001, ge=0, description="Depth quantisation step (0 = none).")


def add_depth_noise(z: np.ndarray, noise: DepthNoise, rng: np.random.Generator) -> np.ndarray:
    if not noise.enabled:
        return z
    z = np.asarray(z, dtype=np.float64)
    sd = z * z * noise.subpixel / (noise.focal_px * noise.baseline_m)
    out = z + rng.standard_normal(z.shape) * sd
    drop = rng.random(z.shape) < noise.dropout
    if noise.edge_dropout > 0:
        jump = np.zeros(z.shape, dtype=bool)
        dx = np.abs(np.diff(z, axis=1)) > noise.edge_jump_m
        dy = np.abs(np.diff(z, axis=0)) > noise.edge_jump_m
        jump[:, 1:] |= dx
        jump[:, :-1] |= dx
        jump[1:, :] |= dy
        jump[:-1, :] |= dy
        drop |= jump & (rng.random(z.shape) < noise.edge_dropout)
    if noise.unit_m > 0:
        out = np.round(out / noise.unit_m) * noise.unit_m
    out[drop] = 0.0
    return out


# --- calibration files -------------------------------------------------------------------
def _read_structured(path: Path) -> Any:
    try:
        text = path.read_text()
    except OSError as exc:
        raise UserError(f"cannot read calibration file: {exc.strerror}", file=str(path)) from None
    if path.suffix.lower() == ".json":
        try:
            return json.loads(text)
        except json.JSONDecodeError as exc:
            raise UserError(f"invalid JSON: {exc.msg}", file=str(path), line=exc.lineno) from None
    import yaml

    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        raise UserError(f"invalid YAML: {getattr(exc, 'problem', exc)}", file=str(path),
                        line=(mark.line + 1) if mark else None) from None


def load_calibration(path: str | Path) -> list[CameraModel]:
    """Cameras from a YAML/JSON calibration file: ``{cameras: [{name, width, height, fx, fy, cx, cy,
    distortion, world_from_camera | eye_m/target_m, rate_hz}, ...]}`` (a single camera mapping is accepted).
    Any problem raises :class:`UserError` naming the file and the field."""
    path = Path(path)
    data = _read_structured(path)
    if isinstance(data, dict) and "cameras" in data:
        items, prefix = data["cameras"], "cameras"
    elif isinstance(data, dict):
        items, prefix = [data], None
    else:
        raise UserError("expected a mapping with a 'cameras' list", file=str(path), field="cameras")
    if not isinstance(items, list) or not items:
        raise UserError("'cameras' must be a non-empty list", file=str(path), field="cameras")
    cams: list[CameraModel] = []
    problems: list[Problem] = []
    for i, item in enumerate(items):
        base = f"{prefix}[{i}]" if prefix else ""
        if not isinstance(item, dict):
            problems.append(Problem("expected a mapping", file=str(path), field=base or "(top level)"))
            continue
        try:
            cams.append(CameraModel.model_validate(item))
        except ValidationError as exc:
            for e in exc.errors():
                loc = ".".join(str(x) for x in e["loc"])
                fld = ".".join(x for x in (base, loc) if x) or base or "(camera)"
                problems.append(Problem(e["msg"], file=str(path), field=fld))
    if problems:
        raise UserError(problems)
    names = [c.name for c in cams]
    if len(set(names)) != len(names):
        raise UserError("camera names must be unique", file=str(path), field="cameras[].name")
    return cams


def save_calibration(path: str | Path, cams: list[CameraModel]) -> None:
    path = Path(path)
    rows = []
    for c in cams:
        k = c.K
        row = {"name": c.name, "width": c.width, "height": c.height, "fx": float(k[0, 0]), "fy": float(k[1, 1]),
               "cx": float(k[0, 2]), "cy": float(k[1, 2]), "distortion": [float(v) for v in c.dist],
               "world_from_camera": np.round(c.T_wc, 6).tolist(), "rate_hz": c.rate_hz}
        rows.append(row)
    data = {"cameras": rows}
    if path.suffix.lower() == ".json":
        path.write_text(json.dumps(data, indent=2))
    else:
        import yaml

        path.write_text(yaml.safe_dump(data, sort_keys=False))
