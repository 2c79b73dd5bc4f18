"""Frame sources behind one interface: simulated pybullet cameras and real cameras.

``source.capture(t_s)`` returns one :class:`Frame` per camera whose next frame is due at
``t_s`` (each camera has its own rate); cameras not due are left out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from subta_vision.cameras import CameraModel, DepthNoise, add_depth_noise, depth_from_buffer

__all__ = ["Frame", "RenderScene", "SimCameraSource", "VideoCaptureSource", "load_egl"]


@dataclass
class Frame:
    camera: CameraModel
    t_s: float
    rgb: np.ndarray | None  # (h, w, 3) uint8
    depth: np.ndarray | None  # (h, w) float metres, 0 = invalid
    seg: np.ndarray | None = None  # (h, w) body ids; simulation and evaluation only
    info: dict = field(default_factory=dict)


class _Scheduler:
    """Which cameras are due: a camera at rate r has frames at k / r; it is due at t when a new k has passed."""

    def __init__(self, cams: list[CameraModel]):
        self.last_k = {c.name: -1 for c in cams}

    def due(self, cam: CameraModel, t_s: float) -> bool:
        k = math.floor(t_s * cam.rate_hz + 1e-9)
        if k > self.last_k[cam.name]:
            self.last_k[cam.name] = k
            return True
        return False


_EGL: dict[int, bool] = {}


def load_egl(cid: int) -> bool:
    """Load pybullet's EGL renderer plugin into client ``cid`` (headless OpenGL; a CPU llvmpipe works)."""
    if cid in _EGL:
        return _EGL[cid]
    import pkgutil

    import pybullet as p

    ok = False
    try:
        egl = pkgutil.get_loader("eglRenderer")
        if egl is not None:
            ok = p.loadPlugin(egl.get_filename(), "_eglRendererPlugin", physicsClientId=cid) >= 0
    except Exception:  # noqa: BLE001 - no EGL here: TinyRenderer
        ok = False
    _EGL[cid] = ok
    return ok


class RenderScene:
    """A render-only copy of a pybullet scene, in its own client, with marker-textured blocks.

    pybullet's EGL renderer only draws bodies created after the plugin was loaded, and the
    robot's client is built before any tracker exists; so the cameras render a mirror: a
    second DIRECT client (EGL loaded first) holding the table and other plain boxes, the
    articulated bodies (reloaded from pybullet_data by body name, e.g. ``panda``) and one
    textured block per block body. :meth:`sync` copies base poses and joint angles from
    the physics client before each render; the physics client is never modified.
    """

    KNOWN_URDFS = {"panda": ("franka_panda", "panda.urdf")}

    def __init__(self, phys_cid: int, block_ids: dict[str, int], size_m: tuple[float, float, float],
                 layout: Any, color_rgb: tuple = (0.80, 0.62, 0.40), renderer: str = "auto"):
        import os
        import tempfile

        import pybullet as p
        import pybullet_data

        from subta_vision.markers import _natural, create_marker_block

        self.p = p
        self.phys = phys_cid
        self.cid = p.connect(p.DIRECT)
        self.egl = False
        if renderer in ("auto", "egl"):
            self.egl = load_egl(self.cid)
            if renderer == "egl" and not self.egl:
                raise RuntimeError("EGL renderer plugin not available")
        self._folder = tempfile.TemporaryDirectory(prefix="subta_vision_")
        self.block_ids = dict(block_ids)
        names = sorted(block_ids, key=_natural)
        by_body = {bid: n for n, bid in block_ids.items()}
        self.moving: list[tuple[int, int]] = []  # (physics body, mirror body) with free bases
        self.articulated: list[tuple[int, int, list[int]]] = []
        self.mirror_of: dict[int, int] = {}
        self.skipped: list[str] = []
        kw = {"physicsClientId": self.cid}
        for k in range(p.getNumBodies(physicsClientId=phys_cid)):
            body = p.getBodyUniqueId(k, physicsClientId=phys_cid)
            pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=phys_cid)
            nj = p.getNumJoints(body, physicsClientId=phys_cid)
            if body in by_body:
                m = create_marker_block(self.cid, size_m, layout, names.index(by_body[body]), Path(self._folder.name),
                                        color_rgb)
                self.moving.append((body, m))
            elif nj > 0:
                bname = p.getBodyInfo(body, physicsClientId=phys_cid)[1].decode()
                if bname not in self.KNOWN_URDFS:
                    self.skipped.append(bname)
                    continue
                urdf = os.path.join(pybullet_data.getDataPath(), *self.KNOWN_URDFS[bname])
                m = p.loadURDF(urdf, pos, orn, useFixedBase=True, flags=p.URDF_ENABLE_CACHED_GRAPHICS_SHAPES, **kw)
                # loadURDF places the link frame; the physics client reports the COM frame: copy it exactly.
                p.resetBasePositionAndOrientation(m, pos, orn, **kw)
                self.articulated.append((body, m, list(range(nj))))
            else:
                shapes = p.getVisualShapeData(body, physicsClientId=phys_cid)
                if not shapes or shapes[0][2] != p.GEOM_BOX:
                    self.skipped.append(f"body {body}")
                    continue
                s0 = shapes[0]
                vis = p.createVisualShape(p.GEOM_BOX, halfExtents=[v / 2 for v in s0[3]], rgbaColor=list(s0[7]),
                                          visualFramePosition=list(s0[5]), visualFrameOrientation=list(s0[6]), **kw)
                m = p.createMultiBody(0.0, -1, vis, pos, orn, **kw)
                if p.getDynamicsInfo(body, -1, physicsClientId=phys_cid)[0] > 0:
                    self.moving.append((body, m))
            self.mirror_of[body] = m
        self.mirror_to_block = {self.mirror_of[bid]: n for n, bid in block_ids.items() if bid in self.mirror_of}
        self.sync()

    def sync(self) -> None:
        p, phys, kw = self.p, self.phys, {"physicsClientId": self.cid}
        for body, m in self.moving:
            pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=phys)
            p.resetBasePositionAndOrientation(m, pos, orn, **kw)
        for body, m, joints in self.articulated:
            for j, st in zip(joints, p.getJointStates(body, joints, physicsClientId=phys), strict=True):
                p.resetJointState(m, j, st[0], **kw)

    def close(self) -> None:
        import contextlib

        with contextlib.suppress(Exception):
            self.p.disconnect(physicsClientId=self.cid)
        self._folder.cleanup()


class SimCameraSource:
    """Renders RGB + depth (+ segmentation) of the robot's pybullet scene for each camera."""

    def __init__(self, cameras: list[CameraModel], scene: RenderScene, noise: DepthNoise | None = None,
                 seed: int = 0, segmentation: bool = False):
        import pybullet as p

        self.p = p
        self.cameras = list(cameras)
        self.scene = scene
        self.cid = scene.cid
        self.noise = noise or DepthNoise()
        self.rng = np.random.default_rng([seed, 7101])
        self.segmentation = segmentation
        self.sched = _Scheduler(self.cameras)
        self.renderer = p.ER_BULLET_HARDWARE_OPENGL if scene.egl else p.ER_TINY_RENDERER
        offset = (0.5, 0.5) if scene.egl else (0.0, 1.0)
        self._mats = {c.name: (c.gl_view(), c.gl_projection(offset)) for c in self.cameras}
        self.render_s = 0.0
        self._synced_at: float | None = None

    @property
    def renderer_name(self) -> str:
        return "egl" if self.renderer == self.p.ER_BULLET_HARDWARE_OPENGL else "tiny"

    def render(self, cam: CameraModel, t_s: float = -1.0, noise: bool = True) -> Frame:
        """Render one camera now (t_s < 0: always sync the scene first)."""
        import time

        p = self.p
        t0 = time.perf_counter()
        if self._synced_at != t_s or t_s < 0:
            self.scene.sync()
            self._synced_at = t_s
        view, proj = self._mats[cam.name]
        flags = 0 if self.segmentation else p.ER_NO_SEGMENTATION_MASK
        img = p.getCameraImage(cam.width, cam.height, view, proj, renderer=self.renderer, flags=flags,
                               shadow=0, physicsClientId=self.cid)
        w, h = int(img[0]), int(img[1])
        rgb = np.asarray(img[2], dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()
        buf = np.asarray(img[3], dtype=np.float64).reshape(h, w)
        z = depth_from_buffer(buf, cam.near_m, cam.far_m)
        z[(buf >= 1.0) | (z < cam.depth_min_m) | (z > cam.depth_max_m)] = 0.0
        if noise:
            z = add_depth_noise(z, self.noise, self.rng)
        seg = None
        if self.segmentation:
            seg = np.asarray(img[4], dtype=np.int64).reshape(h, w)
            seg = np.where(seg >= 0, seg & ((1 << 24) - 1), -1)
        self.render_s += time.perf_counter() - t0
        return Frame(cam, t_s, rgb, z, seg)

    def capture(self, t_s: float, all_cameras: bool = False) -> list[Frame]:
        return [self.render(c, t_s) for c in self.cameras if all_cameras | self.sched.due(c, t_s)]


class VideoCaptureSource:
    """Real cameras through ``cv2.VideoCapture`` (device index or URL/file) with optional depth.

    ``depth_readers`` maps a camera name to a callable returning a depth image in metres
    aligned to the colour image (e.g. a RealSense pipeline); without one, frames carry no depth.
    """

    def __init__(self, cameras: list[CameraModel], devices: dict[str, int | str],
                 depth_readers: dict[str, Any] | None = None):
        import cv2

        self.cameras = list(cameras)
        self.depth_readers = depth_readers or {}
        self.caps = {}
        for c in self.cameras:
            cap = cv2.VideoCapture(devices[c.name])
            if not cap.isOpened():
                raise RuntimeError(f"camera {c.name}: cannot open {devices[c.name]!r}")
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, c.width)
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, c.height)
            self.caps[c.name] = cap
        self.sched = _Scheduler(self.cameras)

    def capture(self, t_s: float, all_cameras: bool = False) -> list[Frame]:
        out = []
        for c in self.cameras:
            if not (all_cameras or self.sched.due(c, t_s)):
                continue
            ok, bgr = self.caps[c.name].read()
            if not ok:
                continue
            depth = self.depth_readers[c.name]() if c.name in self.depth_readers else None
            out.append(Frame(c, t_s, bgr[:, :, ::-1].copy(), depth))
        return out

    def close(self) -> None:
        for cap in self.caps.values():
            cap.release()
