"""ArUco markers on the blocks: face frames, marker ids and sizes, and the textured
block visuals for the simulator.

Faces of the box (block frame: x along the length, y the width, z the height) are
numbered ``0:+x 1:-x 2:+y 3:-y 4:+z 5:-z``. A marker's frame on face f has its z axis
along the face normal, its x axis (``u``) to the right of the printed marker and its y
axis (``v``) up, so the OpenCV corner order (top-left, top-right, bottom-right,
bottom-left) is ``(-s/2, s/2), (s/2, s/2), (s/2, -s/2), (-s/2, -s/2)`` in (x, y).
Block i carries the ids ``6*i + f`` (DICT_4X4_50 holds 50 ids: up to 8 blocks).

cv2 and pybullet are imported inside the functions that need them.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

__all__ = ["MarkerLayout", "FaceMarker", "marker_layout", "FACE_AXES", "create_marker_block", "block_index"]

# (normal, v = image up) per face; u = v x n so that u x v = n.
_FACE_NV = [
    ((1, 0, 0), (0, 0, 1)),
    ((-1, 0, 0), (0, 0, 1)),
    ((0, 1, 0), (0, 0, 1)),
    ((0, -1, 0), (0, 0, 1)),
    ((0, 0, 1), (0, 1, 0)),
    ((0, 0, -1), (0, 1, 0)),
]
FACE_AXES = [(np.cross(np.array(v, float), np.array(n, float)), np.array(v, float), np.array(n, float))
             for n, v in _FACE_NV]


class MarkerLayout(BaseModel):
    """Marker dictionary and how big the markers are printed on the block faces."""

    model_config = ConfigDict(extra="forbid")
    dictionary: str = Field("DICT_4X4_50", description="cv2.aruco predefined dictionary name.")
    ids_per_block: int = Field(6, ge=6, description="Block i has marker ids ids_per_block*i + face (face 0..5).")
    marker_fraction: float = Field(0.80, gt=0.2, le=0.95,
                                   description="Marker side as a fraction of the face's shorter side.")
    marker_max_m: float = Field(0.040, gt=0, description="Largest marker side (m).")
    quiet_fraction: float = Field(0.9, ge=0, le=1, description="White margin around a marker as a fraction "
                                                               "of the free space left on the shorter side.")
    texture_px_per_m: float = Field(4000.0, ge=500, le=20000, description="Texture resolution of the block atlas.")


@dataclass(frozen=True)
class FaceMarker:
    face: int
    size_m: float
    T_bm: np.ndarray  # 4x4: block-from-marker
    corners_b: np.ndarray  # (4, 3) marker corners in the block frame, OpenCV order


def _face_extent(face: int, half: np.ndarray) -> tuple[float, float, float]:
    u, v, n = FACE_AXES[face]
    return (2 * float(np.abs(u) @ half), 2 * float(np.abs(v) @ half), float(np.abs(n) @ half))


def marker_layout(size_m: tuple[float, float, float], layout: MarkerLayout) -> list[FaceMarker]:
    half = np.asarray(size_m, dtype=float) / 2
    out = []
    for f in range(6):
        u, v, n = FACE_AXES[f]
        eu, ev, en = _face_extent(f, half)
        s = min(layout.marker_max_m, layout.marker_fraction * min(eu, ev))
        t = np.eye(4)
        t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = u, v, n, n * en
        h = s / 2
        local = np.array([[-h, h, 0, 1], [h, h, 0, 1], [h, -h, 0, 1], [-h, -h, 0, 1]], dtype=float)
        out.append(FaceMarker(f, s, t, (local @ t.T)[:, :3]))
    return out


def block_index(name: str, names: list[str]) -> int:
    return sorted(names, key=_natural).index(name)


def _natural(name: str) -> tuple:
    digits = "".join(c for c in name if c.isdigit())
    return (name.rstrip("0123456789"), int(digits) if digits else -1, name)


def _dictionary(name: str) -> Any:
    import cv2

    if not hasattr(cv2.aruco, name):
        raise ValueError(f"unknown ArUco dictionary {name!r}")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def _atlas(size_m: tuple[float, float, float], layout: MarkerLayout, block_i: int, color_rgb: tuple) -> tuple:
    """Texture image (RGB uint8) of one block and, per face, its tile rectangle (x0, y0, w, h) in pixels."""
    import cv2

    half = np.asarray(size_m, dtype=float) / 2
    ppm = layout.texture_px_per_m
    markers = marker_layout(size_m, layout)
    pad = 8
    tiles = []
    for f in range(6):
        eu, ev, _ = _face_extent(f, half)
        tiles.append((int(round(eu * ppm)), int(round(ev * ppm))))
    width = max(w for w, _ in tiles) + 2 * pad
    height = sum(h + 2 * pad for _, h in tiles)
    width, height = (width + 3) // 4 * 4, (height + 3) // 4 * 4
    img = np.empty((height, width, 3), dtype=np.uint8)
    img[:] = np.asarray(color_rgb[:3]) * 255
    dic = _dictionary(layout.dictionary)
    rects = []
    y = pad
    for f, (w, h) in enumerate(tiles):
        x0 = pad
        rects.append((x0, y, w, h))
        eu, ev, _ = _face_extent(f, half)
        s = markers[f].size_m
        quiet = layout.quiet_fraction * (min(eu, ev) - s) / 2
        white = int(round((s + 2 * quiet) * ppm))
        mpx = int(round(s * ppm))
        cxp, cyp = x0 + w / 2, y + h / 2
        wx0, wy0 = int(round(cxp - white / 2)), int(round(cyp - white / 2))
        img[wy0:wy0 + white, wx0:wx0 + white] = 255
        mk = cv2.aruco.generateImageMarker(dic, layout.ids_per_block * block_i + f, mpx, borderBits=1)
        mx0, my0 = int(round(cxp - mpx / 2)), int(round(cyp - mpx / 2))
        img[my0:my0 + mpx, mx0:mx0 + mpx] = mk[:, :, None]
        y += h + 2 * pad
    return img, rects


def _obj_text(size_m: tuple[float, float, float], rects: list, tex_w: int, tex_h: int, scale: float,
              mtl: str | None = None) -> str:
    half = np.asarray(size_m, dtype=float) / 2 * scale
    lines = ["# SUBTA marker block"]
    if mtl:
        lines += [f"mtllib {mtl}", "usemtl markers"]
    vts, vns, faces = [], [], []
    for f in range(6):
        u, v, n = FACE_AXES[f]
        eu, ev, en = _face_extent(f, half)
        x0, y0, w, h = rects[f]
        vns.append(n)
        base = len(vts)
        for su, sv in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            p = n * en + su * (eu / 2) * u + sv * (ev / 2) * v
            lines.append(f"v {p[0]:.6f} {p[1]:.6f} {p[2]:.6f}")
            col = x0 + (su + 1) / 2 * w
            row = y0 + (1 - (sv + 1) / 2) * h
            vts.append((col / tex_w, 1.0 - row / tex_h))
        faces.append((base + 1, base + 2, base + 3, f + 1))
        faces.append((base + 1, base + 3, base + 4, f + 1))
    lines += [f"vt {a:.6f} {b:.6f}" for a, b in vts]
    lines += [f"vn {n[0]:.1f} {n[1]:.1f} {n[2]:.1f}" for n in vns]
    lines += [f"f {a}/{a}/{k} {b}/{b}/{k} {c}/{c}/{k}" for a, b, c, k in faces]
    return "\n".join(lines) + "\n"


def create_marker_block(cid: int, size_m: tuple[float, float, float], layout: MarkerLayout, block_i: int,
                        folder: Path, color_rgb: tuple = (0.80, 0.62, 0.40), mass: float = 0.0,
                        collision: bool = False) -> int:
    """A pybullet body for block ``block_i``: a box mesh with per-face UVs and the block's marker atlas
    (pybullet's own box visual maps the whole texture onto every face)."""
    import cv2
    import pybullet as p

    img, rects = _atlas(size_m, layout, block_i, color_rgb)
    png = Path(folder) / f"block_{block_i}.png"
    cv2.imwrite(str(png), img[:, :, ::-1])
    obj = Path(folder) / f"block_{block_i}.obj"
    # The texture goes in the material too: the EGL (OpenGL) renderer takes it from there.
    (Path(folder) / f"block_{block_i}.mtl").write_text(
        f"newmtl markers\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nmap_Kd {png.name}\n")
    obj.write_text(_obj_text(size_m, rects, img.shape[1], img.shape[0], scale=1.0, mtl=f"block_{block_i}.mtl"))
    vis = p.createVisualShape(p.GEOM_MESH, fileName=str(obj), rgbaColor=[1, 1, 1, 1], physicsClientId=cid)
    col = -1
    if collision:
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[v / 2 for v in size_m], physicsClientId=cid)
    body = p.createMultiBody(mass, col, vis, [0, 0, -1], physicsClientId=cid)
    tex = p.loadTexture(str(png), physicsClientId=cid)
    p.changeVisualShape(body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1], physicsClientId=cid)
    return body
