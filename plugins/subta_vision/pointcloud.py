"""Tracker ``pointcloud``: depth from every camera fused into one cloud, blocks registered by ICP.

Tracking (every update): each block is predicted (moved with the hand that reports holding it,
else by its last motion); only the depth pixels inside the projected, grown predicted boxes are
back-projected (every ``stride``-th), the table (known plane z = 0, or a RANSAC plane fitted once
with Open3D) and the gripper boxes removed. Every point goes to the predicted block whose surface
is nearest (within ``crop_margin_m``) - so two stacked blocks, one DBSCAN cluster, still split by
block - and a point-to-plane ICP per block against the exact box (:func:`box_icp`, Tukey weights,
faces turned toward the point's camera only; or Open3D's ICP with ``icp: open3d``) aligns it. A
fit with too few points, a large RMSE or a large jump is rejected: the block keeps its last pose,
marked stale. Re-acquisition (Open3D): the whole voxelised cloud, the points no tracked block
explains, DBSCAN clusters; one-block clusters get a PCA box and ICP, bigger ones (stacks, touching
blocks) are peeled from the top; plausible fits (resting on the table or a block, or held) go to
the nearest stale block's last pose.

Identities: blocks are identical, so names come from tracking. At reset the robot's initial
observation (simulator) gives the names and where each named block starts; the first frame
acquires all blocks and names them by the nearest initial pose. After that only the tracked
state (and the robot's reported hand poses and grasp state, never block ground truth) is used.
"""

from __future__ import annotations

import numpy as np

from subta.contracts import TrackedBlock, WorldState
from subta.geometry import Pose
from subta_vision.base import VisionTracker, gripper_boxes, points_in_boxes
from subta_vision.params import PointCloudParams

__all__ = ["PointCloudTracker", "box_model", "box_distance", "backproject", "box_icp", "box_icp_many"]


def box_model(size_m, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points and outward normals sampled on the surface of a box centred at the origin."""
    half = np.asarray(size_m, dtype=float) / 2
    pts, nrm = [], []
    for axis in range(3):
        a, b = [i for i in range(3) if i != axis]
        ua = np.arange(-half[a] + spacing / 2, half[a], spacing)
        ub = np.arange(-half[b] + spacing / 2, half[b], spacing)
        ga, gb = np.meshgrid(ua, ub)
        for sign in (-1.0, 1.0):
            p = np.zeros((ga.size, 3))
            p[:, a], p[:, b], p[:, axis] = ga.ravel(), gb.ravel(), sign * half[axis]
            n = np.zeros_like(p)
            n[:, axis] = sign
            pts.append(p)
            nrm.append(n)
    return np.concatenate(pts), np.concatenate(nrm)


def box_distance(pts_local: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Unsigned distance of points (block frame) to the box surface."""
    q = np.abs(pts_local) - half
    outside = np.linalg.norm(np.maximum(q, 0.0), axis=-1)
    inside = np.minimum(q.max(axis=-1), 0.0)
    return np.abs(outside + inside)


def backproject(depth: np.ndarray, rays_w: np.ndarray, origin: np.ndarray, stride: int,
                plane: np.ndarray | None = None, min_height: float = 0.0, max_height: float = 0.5,
                mask: np.ndarray | None = None) -> np.ndarray:
    """World points of the valid depth pixels (every stride-th); with ``plane`` (n, d), only the points
    between min_height and max_height above it (tested before the points are built: cheap); with
    ``mask`` (the strided grid's shape), only the pixels it marks."""
    z = depth[::stride, ::stride]
    ok = z > 0
    if mask is not None:
        ok &= mask
    z, rays = z[ok], rays_w[ok]
    if plane is not None:
        h = (rays @ plane[:3]) * z + (origin @ plane[:3] + plane[3])
        keep = (h > min_height) & (h < max_height)
        z, rays = z[keep], rays[keep]
    return origin + rays * z[:, None]


# [w]x = (w @ _SKEW).reshape(3, 3): the cross-product matrix of w
_SKEW = np.zeros((3, 9))
_SKEW[2, 1], _SKEW[1, 2], _SKEW[0, 5] = -1.0, 1.0, -1.0
_SKEW[2, 3], _SKEW[1, 6], _SKEW[0, 7] = 1.0, -1.0, 1.0


def _rodrigues_many(w: np.ndarray) -> np.ndarray:
    """Rotation matrices (M, 3, 3) of rotation vectors (M, 3)."""
    th = np.sqrt((w * w).sum(axis=1))
    small = th < 1e-12
    th_safe = np.where(small, 1.0, th)
    k = (w / th_safe[:, None]) @ _SKEW
    k = k.reshape(-1, 3, 3)
    s = np.where(small, 0.0, np.sin(th))[:, None, None]
    c = np.where(small, 0.0, 1.0 - np.cos(th))[:, None, None]
    return np.eye(3) + s * k + c * (k @ k)


_DAMP = np.array([0.01, 0.01, 0.01, 1.0, 1.0, 1.0])


def box_icp(pts: np.ndarray, init: np.ndarray, half: np.ndarray, stages: list[tuple[float, int]],
            inlier_m: float = 0.008, coarse: int = 0, coarse_fit: float = 0.8, tol_m: float = 5e-5,
            tol_rad: float = 2e-4, damping: float = 1e-4,
            view: np.ndarray | None = None) -> tuple[np.ndarray, float, float, int, int]:
    """Point-to-plane ICP of one block against its exact box surface (Gauss-Newton, Tukey weights).

    ``pts`` (N, 3) world points, ``init`` the 4x4 world-from-block start pose, ``stages`` (Tukey
    cut-off in m, at most this many iterations), coarse to fine; a stage ends once the step is
    below ``tol_m`` and ``tol_rad``. The first ``coarse`` stages run only when fewer than ``coarse_fit`` of
    the points lie within the last cut-off of the start pose (a block that has not moved skips
    them). A point's correspondence is the plane of the face it is nearest to (the axis where
    |q| - half is largest, q in the block frame): residual |q_a| - half_a. The 6x6 step is damped
    toward the current pose, so a single visible face cannot slide along itself. Returns the pose,
    the fraction and RMSE of the points within ``inlier_m`` of the surface, their count and the
    number of iterations. With ``view`` (N, 3: camera-to-point directions) a point can only match a
    face turned toward the camera that saw it; points matching a back face get no weight and do not
    count as inliers (so a box resting on the real block's top face, one height too high, does not
    fit). Several blocks at once: :func:`box_icp_many`.
    """
    return box_icp_many([pts], [init], half, stages, inlier_m, coarse, coarse_fit, tol_m, tol_rad, damping,
                        None if view is None else [view])[0]


def box_icp_many(clouds: list[np.ndarray], inits: list[np.ndarray], half: np.ndarray,
                 stages: list[tuple[float, int]], inlier_m: float = 0.008, coarse: int = 0,
                 coarse_fit: float = 0.8, tol_m: float = 5e-5, tol_rad: float = 2e-4, damping: float = 1e-4,
                 views: list[np.ndarray] | None = None) -> list[tuple[np.ndarray, float, float, int, int]]:
    """:func:`box_icp` of several blocks (one point set and start pose each) at once: every Gauss-Newton
    iteration handles all blocks that have not finished yet in one pass over their points (each block
    follows its own stages and stops on its own, as it would alone). Points are kept as (3, N) rows
    (x, y, z): numpy is several times faster on long rows than on (N, 3) arrays."""
    if not clouds:
        return []
    counts = [len(c) for c in clouds]
    pts = np.concatenate([np.asarray(c, dtype=float).reshape(-1, 3) for c in clouds]).T
    view = None if views is None else np.concatenate([np.asarray(v, dtype=float).reshape(-1, 3) for v in views]).T
    return _box_icp_rows(pts, counts, inits, half, stages, inlier_m, coarse, coarse_fit, tol_m, tol_rad, damping,
                         view)


def _box_icp_rows(pts: np.ndarray, counts, inits: list[np.ndarray], half: np.ndarray,
                  stages: list[tuple[float, int]], inlier_m: float = 0.008, coarse: int = 0, coarse_fit: float = 0.8,
                  tol_m: float = 5e-5, tol_rad: float = 2e-4, damping: float = 1e-4, view: np.ndarray | None = None):
    """:func:`box_icp_many` on (3, N) rows: the blocks' points one after the other (``counts`` each),
    ``view`` likewise (or None)."""
    nb = len(inits)
    half = np.asarray(half, dtype=float)
    counts = np.asarray(counts, dtype=int)
    starts = np.concatenate([[0], np.cumsum(counts)])
    pts = np.ascontiguousarray(pts, dtype=float)
    if view is not None:
        norm = np.sqrt(view[0] * view[0] + view[1] * view[1] + view[2] * view[2])
        view = np.ascontiguousarray(view / np.maximum(norm, 1e-9))
    rot = np.array([np.asarray(t, dtype=float)[:3, :3] for t in inits])
    pos = np.array([np.asarray(t, dtype=float)[:3, 3] for t in inits])
    cut = [float(k) for k, _n in stages]
    n_its = [int(n) for _k, n in stages]
    last = len(stages)
    hcol = half[:, None]

    # One workspace for every (3 or more, n) temporary: fresh arrays this size cost page faults each time.
    big = max(int(starts[-1]), 1)
    work = np.empty((25, big))
    flat, ar = work.reshape(-1), np.arange(big)

    def frame(p, ids, seg, n):
        """Offsets from the block centres and block-frame coordinates of p, (3, n) each."""
        d, q = work[0:3, :n], work[3:6, :n]
        for i, s, e in zip(ids, seg[:-1], seg[1:], strict=True):
            np.subtract(p[:, s:e], pos[i][:, None], out=d[:, s:e])
            np.matmul(rot[i].T, d[:, s:e], out=q[:, s:e])
        return d, q

    def face(q, n):
        """Per point: the face axis (0-2) the point is nearest to - the largest |q| - half (the first
        on ties, like argmax) - its signed excess r, and the sign of q along it (True: +)."""
        ex = np.abs(q, out=work[6:9, :n])
        ex -= hcol
        m1 = ex[1] > ex[0]
        best = np.maximum(ex[0], ex[1])
        m2 = ex[2] > best
        r = np.maximum(best, ex[2])
        a = m1.astype(np.intp)
        a[m2] = 2
        up = flat[(3 + a) * big + ar[:n]] > 0  # q is rows 3-5 of the workspace
        return a, r, up

    def normals(ids, blk6, a, up, n):
        """World normals (3, n) of the chosen faces: +-column a of each block's rotation (``blk6``: six
        times each point's index into ``ids``)."""
        table = np.empty((3, len(ids), 3, 2))  # xyz, block, axis, sign (-, +)
        table[..., 1] = rot[ids].transpose(1, 0, 2)
        table[..., 0] = -table[..., 1]
        idx = a * 2
        idx += blk6
        idx += up
        return np.take(table.reshape(3, -1), idx, axis=1, out=work[9:12, :n])

    stage = np.zeros(nb, dtype=int)
    first = None  # the start poses' frame and faces, reused by the first iteration
    if coarse and stages:
        n = pts.shape[1]
        d, q = frame(pts, range(nb), starts, n)
        a, r, up = face(q, n)
        # box_distance from the excesses face() left in rows 6-8: |outside + inside|, inside = min(r, 0)
        o = np.maximum(work[6:9, :n], 0.0, out=work[9:12, :n])
        o *= o
        near = np.abs(np.sqrt(o[0] + o[1] + o[2]) + np.minimum(r, 0.0)) < stages[-1][0]
        for i in range(nb):
            if counts[i] and near[starts[i]:starts[i + 1]].mean() >= coarse_fit:
                stage[i] = min(coarse, last)
        first = (d, q, a, r, up)
    it = np.zeros(nb, dtype=int)
    iters = np.zeros(nb, dtype=int)

    def settle(i):
        """Move block i past its finished (or empty) stages."""
        while stage[i] < last and it[i] >= n_its[stage[i]]:
            stage[i] += 1
            it[i] = 0

    for i in range(nb):
        settle(i)
        if counts[i] == 0:  # no points: a zero step per stage (it converges at once), no work to do
            iters[i] = sum(1 for m in n_its[stage[i]:] if m > 0)
            stage[i] = last
    prev, p_a, v_a, seg = list(range(nb)), pts, view, starts
    blk6 = np.repeat(np.arange(nb) * 6, counts)
    damp = np.diag(_DAMP)
    while True:
        ids = [i for i in range(nb) if stage[i] < last]
        if not ids:
            break
        if ids != prev:  # some blocks have finished: only the others' points from now on
            p_a = np.concatenate([pts[:, starts[i]:starts[i + 1]] for i in ids], axis=1)
            v_a = None if view is None else np.concatenate([view[:, starts[i]:starts[i + 1]] for i in ids], axis=1)
            seg = np.concatenate([[0], np.cumsum(counts[ids])])
            blk6 = np.repeat(np.arange(len(ids)) * 6, counts[ids])
            prev = ids
        n = p_a.shape[1]
        inv_k = np.repeat([1.0 / cut[stage[i]] for i in ids], counts[ids])
        if first is not None and len(ids) == nb:
            d, q, a, r, up = first
        else:
            d, q = frame(p_a, ids, seg, n)
            a, r, up = face(q, n)
        first = None
        u = r * inv_k
        u *= u
        w = np.maximum(1.0 - u, 0.0)
        w *= w  # Tukey
        n_w = normals(ids, blk6, a, up, n)
        if v_a is not None:
            w *= (n_w[0] * v_a[0] + n_w[1] * v_a[1] + n_w[2] * v_a[2]) < 0.1
        jac = work[12:19, :n]
        np.multiply(d[1], n_w[2], out=jac[0])  # d x n: rotation about the centre
        jac[0] -= d[2] * n_w[1]
        np.multiply(d[2], n_w[0], out=jac[1])
        jac[1] -= d[0] * n_w[2]
        np.multiply(d[0], n_w[1], out=jac[2])
        jac[2] -= d[1] * n_w[0]
        jac[3:6] = n_w
        jac[6] = r
        wj = np.multiply(jac[:6], w, out=work[19:25, :n])
        m = len(ids)
        h, g = np.empty((m, 6, 6)), np.empty((m, 6))
        for k, (s, e) in enumerate(zip(seg[:-1], seg[1:], strict=True)):
            hg = wj[:, s:e] @ jac[:, s:e].T
            h[k], g[k] = hg[:, :6], hg[:, 6]
        h += (damping * np.maximum(np.add.reduceat(w, seg[:-1]), 1.0))[:, None, None] * damp
        step = -np.linalg.solve(h, g[:, :, None])[:, :, 0]
        # Data moved by D(p) = R_d (p - c) + c + v matches the model, so the block moves by D^-1.
        rd_t = _rodrigues_many(step[:, :3]).transpose(0, 2, 1)
        pos[ids] -= np.einsum("mij,mj->mi", rd_t, step[:, 3:])
        rot[ids] = rd_t @ rot[ids]
        done = (np.abs(step[:, 3:]).max(axis=1) < tol_m) & (np.abs(step[:, :3]).max(axis=1) < tol_rad)
        for k, i in enumerate(ids):
            iters[i] += 1
            it[i] = n_its[stage[i]] if done[k] else it[i] + 1
            settle(i)
    _d, q = frame(pts, range(nb), starts, pts.shape[1])
    dist = _box_distance_rows(q, half)
    inl = dist < inlier_m
    if view is not None:
        a, _r, up = face(q, q.shape[1])
        n_w = normals(list(range(nb)), np.repeat(np.arange(nb) * 6, counts), a, up, q.shape[1])
        inl &= (n_w[0] * view[0] + n_w[1] * view[1] + n_w[2] * view[2]) < 0.1
    out = []
    for i in range(nb):
        s, e = starts[i], starts[i + 1]
        n_in = int(np.count_nonzero(inl[s:e]))
        rmse = float(np.sqrt(np.mean(dist[s:e][inl[s:e]] ** 2))) if n_in else float("inf")
        t = np.eye(4)
        t[:3, :3], t[:3, 3] = rot[i], pos[i]
        out.append((t, n_in / max(int(counts[i]), 1), rmse, n_in, int(iters[i])))
    return out


_CORNERS = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)


def _roi_mask(shape: tuple[int, int], stride: int, poses: list[np.ndarray], half_out: np.ndarray,
              t_cw: np.ndarray, k: np.ndarray) -> np.ndarray | None:
    """Strided-grid mask of the image regions the (inflated) predicted blocks project to (the convex
    hull of each box's 8 projected corners); None: some block reaches behind the camera (use all)."""
    import cv2

    mask = np.zeros(shape, dtype=np.uint8)
    local = _CORNERS * half_out
    for t in poses:
        xc = (local @ t[:3, :3].T + t[:3, 3]) @ t_cw[:3, :3].T + t_cw[:3, 3]
        if np.any(xc[:, 2] < 0.05):
            return None
        uv = np.stack([k[0, 0] * xc[:, 0] / xc[:, 2] + k[0, 2], k[1, 1] * xc[:, 1] / xc[:, 2] + k[1, 2]], 1)
        uv = np.clip(uv / stride, -4 * max(shape), 4 * max(shape))
        hull = cv2.convexHull(np.round(uv).astype(np.int32))
        cv2.fillConvexPoly(mask, hull, 1)
    # Grow by a pixel: the hull of rounded corners can miss the rim.
    return cv2.dilate(mask, np.ones((3, 3), np.uint8)).astype(bool)


def _roi_crop(uv: np.ndarray, shape: tuple[int, int]):
    """The image rectangle (x0, y0, x1, y1, strided grid) and its mask of the regions ``uv`` ((B, 8, 2)
    strided pixel coordinates of B boxes' corners) cover: the convex hull of each box's corners, grown
    by a pixel, as :func:`_roi_mask` draws them; only that rectangle is drawn and searched. None: no
    pixel."""
    import cv2

    gh, gw = shape
    uv = np.round(np.clip(uv, -4 * max(shape), 4 * max(shape))).astype(np.int32)
    lo, hi = uv.reshape(-1, 2).min(axis=0), uv.reshape(-1, 2).max(axis=0)
    # The hulls lie within [lo, hi], the grown mask within a pixel more.
    x0, y0 = max(int(lo[0]) - 1, 0), max(int(lo[1]) - 1, 0)
    x1, y1 = min(int(hi[0]) + 2, gw), min(int(hi[1]) + 2, gh)
    if x1 <= x0 or y1 <= y0:
        return None
    mask = np.zeros((y1 - y0, x1 - x0), dtype=np.uint8)
    off = np.array([x0, y0], dtype=np.int32)
    for box in uv:
        cv2.fillConvexPoly(mask, cv2.convexHull(box - off), 1)
    return x0, y0, x1, y1, cv2.dilate(mask, np.ones((3, 3), np.uint8)).view(bool)


def _box_distance_rows(q: np.ndarray, half: np.ndarray) -> np.ndarray:
    """:func:`box_distance` of (3, n) block-frame coordinates (rows x, y, z)."""
    e = np.abs(q) - half[:, None]
    o = np.maximum(e, 0.0)
    o *= o
    outside = np.sqrt(o[0] + o[1] + o[2])
    inside = np.minimum(np.maximum(np.maximum(e[0], e[1]), e[2]), 0.0)
    return np.abs(outside + inside)


class PointCloudTracker(VisionTracker):
    def __init__(self, params: PointCloudParams | None = None, source=None):
        super().__init__(params or PointCloudParams(), source)

    def reset(self, ctx) -> None:
        import open3d as o3d

        super().reset(ctx)
        self.o3d = o3d
        reg = o3d.pipelines.registration
        p = self.params
        mp, mn = box_model(self.size, p.model_spacing_m)
        self.model = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(mp))
        self.model.normals = o3d.utility.Vector3dVector(mn)
        self.estimation = reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=p.max_corr_m / 2))
        self.criteria = reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6,
                                                   max_iteration=p.icp_iterations)
        self._rays, self._proj = {}, {}
        for cam in self.cams:
            t = cam.T_wc
            self._rays[cam.name] = (cam.rays(p.stride) @ t[:3, :3].T, t[:3, 3].copy())
            self._proj[cam.name] = (cam.K, np.linalg.inv(t))
        self._cam_index = {cam.name: i for i, cam in enumerate(self.cams)}
        self._origins = np.array([self._rays[cam.name][1] for cam in self.cams]).reshape(-1, 3)
        self._height_rays: dict = {}  # per camera and plane: each pixel ray's height gain per metre of depth
        self._grid: dict = {}  # per camera: strided pixel indices and their depth pixels (see _track_cloud)
        self.plane = np.array([0.0, 0.0, 1.0, 0.0])  # n . x + d = 0, n up
        self._plane_fitted = p.table_plane == "known"
        self.last_cloud = np.zeros((0, 3))
        self.last_owner = np.zeros(0, dtype=int)

    # --- cloud ------------------------------------------------------------------------
    def _track_cloud(self, frames, poses: list[np.ndarray]):
        """The tracking cloud: only the depth pixels inside the image regions of the (inflated) predicted
        blocks ``poses``, only those between table_clearance_m and 0.5 m above the table plane. Per
        camera the corners of all boxes are projected at once and only the rectangle holding their
        regions is searched; the height test runs on the pixel grid (per-pixel ray heights are
        precomputed), so a point is built only for the pixels kept. Returns the points and the index
        of the camera that saw each (into ``self._origins``). The gripper boxes are not removed here
        (:meth:`process` removes them from the points some block owns)."""
        p = self.params
        s = p.stride
        n_up, off = self.plane[:3], float(self.plane[3])
        key = tuple(self.plane)
        rot = np.array([t[:3, :3] for t in poses])
        ctr = np.array([t[:3, 3] for t in poses])
        corners = np.einsum("bij,kj->bki", rot, _CORNERS * (self.half + p.roi_margin_m)) + ctr[:, None, :]
        parts, cams = [], []
        for f in frames:
            if f.depth is None:
                continue
            name = f.camera.name
            rays_w, origin = self._rays[name]
            gh, gw = rays_w.shape[:2]
            hr = self._height_rays.get(name)
            if hr is None or hr[0] != key:
                hr = (key, rays_w @ n_up, float(origin @ n_up) + off, np.ascontiguousarray(rays_w.reshape(-1, 3).T))
                self._height_rays[name] = hr
            _key, gain, h0, ray_rows = hr
            k, t_cw = self._proj[name]
            xc = corners.reshape(-1, 3) @ t_cw[:3, :3].T + t_cw[:3, 3]
            if np.any(xc[:, 2] < 0.05):  # a block reaches behind the camera: search the whole image
                x0, y0, x1, y1, mask = 0, 0, gw, gh, None
            else:
                uv = np.stack([k[0, 0] * xc[:, 0] / xc[:, 2] + k[0, 2], k[1, 1] * xc[:, 1] / xc[:, 2] + k[1, 2]], 1)
                crop = _roi_crop((uv / s).reshape(len(poses), 8, 2), (gh, gw))
                if crop is None:
                    continue
                x0, y0, x1, y1, mask = crop
            if mask is None:
                z = f.depth[::s, ::s]
                h = gain * z
                h += h0
                yy, xx = np.nonzero((h > p.table_clearance_m) & (h < 0.5) & (z > 0))
                zk, pix = z[yy, xx], yy * gw + xx
            else:  # the mask's pixels first (a third of the rectangle), then their depths and heights
                depth = f.depth
                grid = self._grid.get(name)
                if grid is None or grid[0] != depth.shape:
                    # Each strided pixel's index and its depth pixel's flat index (built once per camera).
                    ys, xs = np.arange(gh) * s, np.arange(gw) * s
                    grid = (depth.shape, np.arange(gh * gw).reshape(gh, gw),
                            (ys[:, None] * depth.shape[1] + xs[None, :]).ravel())
                    self._grid[name] = grid
                pix = grid[1][y0:y1, x0:x1][mask]
                zk = np.ravel(depth)[grid[2][pix]]
                h = gain.ravel()[pix] * zk
                h += h0
                keep = np.flatnonzero((h > p.table_clearance_m) & (h < 0.5) & (zk > 0))
                zk, pix = zk[keep], pix[keep]
            part = np.take(ray_rows, pix, axis=1)  # (3, n): rows are much faster than (n, 3) here
            part *= zk
            part += origin[:, None]
            parts.append(part)
            cams.append(np.full(len(zk), self._cam_index[name], dtype=np.intp))
        if not parts:
            return np.zeros((0, 3)), np.zeros(0, dtype=np.intp)
        # (n, 3) points, a view of (3, n) rows (what _owners and _track work on)
        return np.concatenate(parts, axis=1).T, np.concatenate(cams)

    def _cloud(self, frames, world: WorldState, around: list[np.ndarray] | None = None):
        """Fused cloud above the table, gripper boxes removed. ``around``: only the pixels whose image
        regions hold these (inflated) block poses - tracking needs no more - no voxel grid, and the
        result is (points, the position of the camera that saw each)."""
        p = self.params
        parts, eyes = [], []
        plane_known = self._plane_fitted
        for f in frames:
            if f.depth is None:
                continue
            rays_w, origin = self._rays[f.camera.name]
            plane = self.plane if self._plane_fitted else None
            mask = None
            if around is not None:
                k, t_cw = self._proj[f.camera.name]
                mask = _roi_mask(rays_w.shape[:2], p.stride, around, self.half + p.roi_margin_m, t_cw, k)
            parts.append(backproject(f.depth, rays_w, origin, p.stride, plane, p.table_clearance_m, mask=mask))
            eyes.append(np.broadcast_to(origin, parts[-1].shape))
        pts = np.concatenate(parts) if parts else np.zeros((0, 3))
        eye = np.concatenate(eyes) if eyes else np.zeros((0, 3))
        if not self._plane_fitted and len(pts) > 500:
            pcd = self.o3d.geometry.PointCloud(self.o3d.utility.Vector3dVector(pts))
            plane, _ = pcd.segment_plane(distance_threshold=0.004, ransac_n=3, num_iterations=200)
            plane = np.asarray(plane, dtype=float)
            if plane[2] < 0:
                plane = -plane
            self.plane = plane / np.linalg.norm(plane[:3])
            self._plane_fitted = True
        if not plane_known:  # the plane was fitted just now: the points are not filtered yet
            height = pts @ self.plane[:3] + self.plane[3]
            keep = (height > p.table_clearance_m) & (height < 0.5)
            pts, eye = pts[keep], eye[keep]
        if p.robot_mask and world.robot is not None and len(pts):
            keep = ~points_in_boxes(pts, gripper_boxes(world.robot))
            pts, eye = pts[keep], eye[keep]
        if around is not None:
            return pts, eye
        if p.voxel_m > 0 and len(pts):
            pcd = self.o3d.geometry.PointCloud(self.o3d.utility.Vector3dVector(pts))
            pts = np.asarray(pcd.voxel_down_sample(p.voxel_m).points)
        return pts

    # --- registration -----------------------------------------------------------------
    def _icp(self, pts_w: np.ndarray, init: np.ndarray, max_corr: float, iters: int | None = None):
        o3d = self.o3d
        inv = np.linalg.inv(init)
        src = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts_w @ inv[:3, :3].T + inv[:3, 3]))
        crit = self.criteria if iters is None else o3d.pipelines.registration.ICPConvergenceCriteria(
            relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=iters)
        est = self.estimation if iters is None else o3d.pipelines.registration.TransformationEstimationPointToPlane(
            o3d.pipelines.registration.TukeyLoss(k=max_corr / 2))
        res = o3d.pipelines.registration.registration_icp(src, self.model, max_corr, np.eye(4), est, crit)
        t = init @ np.linalg.inv(np.asarray(res.transformation))
        n_in = int(round(res.fitness * len(pts_w)))
        return t, float(res.fitness), float(res.inlier_rmse), n_in

    def _acquire(self, pts: np.ndarray, depth: int = 0) -> list[tuple[np.ndarray, float, float, int]]:
        """Block poses found in unexplained points: DBSCAN clusters, a PCA box each, then ICP. From a
        cluster bigger than one block (a stack, touching blocks) blocks are peeled off from the top
        (:meth:`_peel`) while one fits; what is left is searched once more."""
        p = self.params
        if len(pts) < p.min_points:
            return []
        o3d = self.o3d
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        labels = np.asarray(pcd.cluster_dbscan(eps=p.dbscan_eps_m, min_points=p.dbscan_min_points))
        found = []
        dims = np.sort(np.asarray(self.size))[::-1]
        for lab in range(labels.max() + 1 if len(labels) else 0):
            c = pts[labels == lab]
            if len(c) < p.min_points:
                continue
            centre = c.mean(axis=0)
            _, vecs = np.linalg.eigh(np.cov((c - centre).T))
            r = vecs[:, ::-1].copy()  # principal axes, longest spread first
            # Extents in the cluster's own principal frame (an axis-aligned box of a yawed block is
            # larger than the block's diagonal).
            lo, hi = np.percentile((c - centre) @ r, [2, 98], axis=0)
            if np.any(hi - lo > dims + 0.02):  # more than one block: peel them off from the top
                rest = c
                for _ in range(6):
                    top = self._peel(rest) if len(rest) >= p.min_points else None
                    if top is None:
                        break
                    found.append(top)
                    t = top[0]
                    # A tight margin: the block below keeps its side faces under the peeled one.
                    rest = rest[box_distance((rest - t[:3, 3]) @ t[:3, :3], self.half) > 0.006]
                if depth < 1 and len(rest) >= p.min_points:
                    found += self._acquire(rest, depth + 1)
                continue
            best = None
            for flip in (np.diag([1, 1, 1]), np.diag([1, -1, -1]), np.diag([-1, 1, -1])):
                init = np.eye(4)
                init[:3, :3] = self._block_axes(r @ flip)
                init[:3, 3] = centre
                best = self._better(best, self._fit_from(c, init))
            if best is not None and best[1] > 0.6 and best[2] < p.max_rmse_m and self._plausible(best[0]):
                found.append(best)
        return found

    def _plausible(self, t: np.ndarray) -> bool:
        """A block rests above the table: its lowest corner at most 5 mm below the table plane."""
        return float((self._corners(t) @ self.plane[:3] + self.plane[3]).min()) > -0.005

    def _supported(self, t: np.ndarray, others: list[np.ndarray], hands: list[np.ndarray]) -> bool:
        """Plausibility of an acquired pose: a block lies on the table, on another block, or is within
        10 cm of one of ``hands`` (positions of the hands that report holding it) - it does not float,
        so arm or gripper points that happen to look like a box are not taken for a block."""
        low = self._corners(t) @ self.plane[:3] + self.plane[3]
        bottom = float(low.min())
        if bottom < 0.01:
            return True
        if any(float(np.linalg.norm(t[:3, 3] - h)) < 0.10 for h in hands):
            return True
        reach = float(np.linalg.norm(self.half[:2])) * 2
        for o in others:
            top = float((self._corners(o) @ self.plane[:3] + self.plane[3]).max())
            if abs(top - bottom) < 0.012 and float(np.linalg.norm(o[:2, 3] - t[:2, 3])) < reach:
                return True
        return False

    def _corners(self, t: np.ndarray) -> np.ndarray:
        return (np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * self.half) \
            @ t[:3, :3].T + t[:3, 3]

    def _block_axes(self, r: np.ndarray) -> np.ndarray:
        """Rotation whose block axes (longest dimension first) follow the columns of ``r``, right-handed."""
        out = np.empty((3, 3))
        out[:, np.argsort(-np.asarray(self.size), kind="stable")] = r
        if np.linalg.det(out) < 0:
            out[:, int(np.argmin(self.size))] *= -1
        return out

    def _fit_from(self, c: np.ndarray, init: np.ndarray):
        t, *_r = self._icp(c, init, 0.02, iters=30)
        return self._icp(c, t, self.params.max_corr_m)

    @staticmethod
    def _better(best, cand):
        return cand if best is None or (cand[1], -cand[2]) > (best[1], -best[2]) else best

    def _peel(self, c: np.ndarray):
        """The top block of a cluster bigger than one block. The highest layer of points is taken as
        a top face - all of it (pieces of one face split by a block lying across it) and its biggest
        connected piece (one of several blocks of the same height) - its centre and principal
        direction give the yaw, its height the centre; each of the three resting orientations is
        fitted by ICP on the points near that hypothesis. The plausible fit explaining the most
        points, or None."""
        p = self.params
        size = np.asarray(self.size)
        reach = float(np.linalg.norm(self.half)) + 0.01
        top = float(np.percentile(c[:, 2], 99))
        layer = c[c[:, 2] > top - 0.005]
        patches = [layer]
        if len(layer) >= p.dbscan_min_points:
            lab = np.asarray(self.o3d.geometry.PointCloud(self.o3d.utility.Vector3dVector(layer)).cluster_dbscan(
                eps=p.dbscan_eps_m, min_points=min(p.dbscan_min_points, len(layer))))
            if lab.max() > 0:
                patches.append(layer[lab == np.bincount(lab[lab >= 0]).argmax()])
        best = None
        for patch in patches:
            if len(patch) < 5:
                continue
            ctr = patch[:, :2].mean(axis=0)
            _, v2 = np.linalg.eigh(np.cov((patch[:, :2] - ctr).T))
            major = np.array([v2[0, 1], v2[1, 1], 0.0])
            minor = np.array([-major[1], major[0], 0.0])
            # Which dimension is vertical: flat (thinnest up), on a side, on an end.
            for up in np.argsort(size):
                horiz = [i for i in np.argsort(-size) if i != up]
                rot = np.zeros((3, 3))
                rot[:, horiz[0]], rot[:, horiz[1]], rot[:, up] = major, minor, [0.0, 0.0, 1.0]
                if np.linalg.det(rot) < 0:
                    rot[:, horiz[1]] *= -1
                init = np.eye(4)
                init[:3, :3] = rot
                init[:3, 3] = [ctr[0], ctr[1], top - size[up] / 2]
                near = c[box_distance((c - init[:3, 3]) @ rot, self.half) < 0.015]
                near = near[np.linalg.norm(near - init[:3, 3], axis=1) < reach]
                if len(near) < p.min_points:
                    continue
                fit = self._fit_from(near, init)
                if fit[1] >= 0.6 and fit[2] <= p.max_rmse_m and self._plausible(fit[0]) and \
                        (best is None or fit[3] > best[3]):
                    best = fit
        return best

    def _owners(self, pts: np.ndarray, poses: list[np.ndarray]) -> np.ndarray:
        """Index of the pose whose box surface is nearest each point (within crop_margin_m), else -1."""
        owner = np.full(len(pts), -1)
        if not poses or not len(pts):
            return owner
        rows = np.ascontiguousarray(pts.T)  # (3, n): numpy is much faster on long rows
        best = np.full(len(pts), np.inf)
        reach = float(np.linalg.norm(self.half)) + self.params.crop_margin_m
        ctr = np.array([t[:3, 3] for t in poses])
        # Squared distances to every block centre at once (|p|^2 - 2 p.c + |c|^2): the bounding sphere test
        r2 = ctr @ rows
        r2 *= -2.0
        r2 += rows[0] * rows[0] + rows[1] * rows[1] + rows[2] * rows[2]
        r2 += (ctr * ctr).sum(axis=1)[:, None]
        for j, t in enumerate(poses):
            near = np.flatnonzero(r2[j] < reach * reach)
            if not len(near):
                continue
            d = np.take(rows, near, axis=1)
            d -= ctr[j][:, None]
            dist = _box_distance_rows(t[:3, :3].T @ d, self.half)
            closer = dist < best[near]  # strictly: the first pose wins ties, as argmin would
            sel = near[closer]
            best[sel] = dist[closer]
            owner[sel] = j
        owner[best >= self.params.crop_margin_m] = -1
        return owner

    def _track(self, pts: np.ndarray, owner: np.ndarray, names: list[str], pred: dict[str, np.ndarray],
               eye: np.ndarray | None = None, cam: np.ndarray | None = None):
        """One ICP per block with enough owned points, from its predicted pose; gated fits. The viewing
        directions come from ``eye`` (the position of the camera that saw each point) or ``cam`` (its
        index into ``self._origins``)."""
        p = self.params
        sels, ok = [], []
        for j, n in enumerate(names):
            sel = np.flatnonzero(owner == j)
            if len(sel) < p.min_points:
                continue
            if len(sel) > p.max_points_per_block:  # evenly thinned: ICP cost is per point
                sel = sel[np.linspace(0, len(sel) - 1, p.max_points_per_block).astype(int)]
            sels.append(sel)
            ok.append(n)
        if not ok:
            return {}
        init = [pred[n] for n in ok]
        mc = p.max_corr_m
        if p.icp == "box":
            stages = [(2.0 * mc, 4), (mc, 4), (0.75 * mc, p.icp_iterations)]
            every = np.concatenate(sels)
            rows = np.take(pts.T, every, axis=1)  # (3, n); take is much faster than fancy indexing here
            view = None
            if eye is not None:
                view = rows - np.take(eye.T, every, axis=1)
            elif cam is not None:
                view = rows - np.take(self._origins.T, cam[every], axis=1)
            counts = [len(x) for x in sels]
            res = [r[:4] for r in _box_icp_rows(rows, counts, init, self.half, stages, mc, coarse=2,
                                                tol_m=p.icp_tol_m, tol_rad=p.icp_tol_rad, view=view)]
        else:
            groups = [pts[sel] for sel in sels]
            res = []
            for own, t0 in zip(groups, init, strict=True):
                # Coarse then fine: the coarse pass catches motion the prediction missed.
                t, *_r = self._icp(own, t0, 2.0 * mc, iters=max(3, p.icp_iterations // 2))
                res.append(self._icp(own, t, mc))
        poses = [r[0] for r in res]
        fit = [r[1] for r in res]
        rmse_fit = [r[2] for r in res]
        n_in = [r[3] for r in res]
        seen = {}
        for k, n in enumerate(ok):
            t = poses[k]
            jump = np.linalg.norm(t[:3, 3] - pred[n][:3, 3])
            if n_in[k] < p.min_points or rmse_fit[k] > p.max_rmse_m or jump > p.max_jump_m or \
                    not np.all(np.isfinite(t)):
                continue
            conf = float(min(1.0, n_in[k] / (4.0 * p.min_points)) * fit[k])
            seen[n] = TrackedBlock(Pose.from_matrix(t[:3, :3], t[:3, 3]), conf, stale=False)
        return seen

    def process(self, frames, world: WorldState) -> dict[str, TrackedBlock]:
        p = self.params
        pred = self._predict(world)
        first = not self.state
        seen: dict[str, TrackedBlock] = {}
        names = [n for n in self.names if n in pred and self.state[n].confidence > 0]
        pts, owner = np.zeros((0, 3)), np.zeros(0, dtype=int)
        if names:
            # Tracking needs only the pixels around the predicted blocks: the crop is made in the
            # images, before any point is built.
            around = [pred[n] for n in names]
            if self._plane_fitted:
                pts, cam = self._track_cloud(frames, around)
                owner = self._owners(pts, around)
                if p.robot_mask and world.robot is not None:
                    # Only the points some block owns matter: the gripper boxes are removed from those,
                    # and only a box that reaches some block's owner sphere can hold any.
                    reach = float(np.linalg.norm(self.half)) + p.crop_margin_m
                    ctr = np.array([t[:3, 3] for t in around])
                    boxes = [(t, h) for t, h in gripper_boxes(world.robot)
                             if np.linalg.norm(ctr - t[:3, 3], axis=1).min() <= float(np.linalg.norm(h)) + reach]
                    own = np.flatnonzero(owner >= 0) if boxes else np.zeros(0, dtype=int)
                    drop = own[points_in_boxes(pts[own], boxes)] if boxes else own
                    if len(drop):
                        keep = np.ones(len(pts), dtype=bool)
                        keep[drop] = False
                        pts, cam, owner = pts[keep], cam[keep], owner[keep]
                seen = self._track(pts, owner, names, pred, cam=cam)
            else:
                pts, eye = self._cloud(frames, world, around=around)
                owner = self._owners(pts, around)
                seen = self._track(pts, owner, names, pred, eye)
            lut = np.array([self.names.index(n) for n in names] + [-1])
            owner = lut[owner]
        # Moved predictions of held blocks count even when the fingers hide them.
        for n in names:
            if n not in seen and not np.allclose(pred[n], self.state[n].pose.matrix()):
                prev = self.state[n]
                self.state[n] = TrackedBlock(Pose.from_matrix(pred[n][:3, :3], pred[n][:3, 3]), prev.confidence,
                                             prev.stale)
        missing = [n for n in self.names if n not in seen]
        if missing and (first or self.n_updates % p.reacquire_every == 0):
            # Re-acquisition looks at the whole cloud: the points no block tracked now explains.
            pts = self._cloud(frames, world)
            owner = self._owners(pts, [seen[n].pose.matrix() for n in seen])
            free = pts[owner < 0]
            lut = np.array([self.names.index(n) for n in seen] + [-1])
            owner = lut[owner]  # -1 stays -1 (the last entry)
            found = self._acquire(free)
            # Plausibility: on the table, on a block, or held - near the hand that reports holding
            # that very block (a hand that holds nothing does not make floating points a block).
            others = [tb.pose.matrix() for n, tb in {**self.state, **seen}.items() if not tb.stale]
            holding: dict[str, list] = {}
            if world.robot is not None:
                for h, b in world.robot.grasped.items():
                    if b and h in world.robot.ee:
                        holding.setdefault(b, []).append(world.robot.ee[h].p)
            resting = [self._supported(f[0], others + [g[0] for g in found if g is not f], []) for f in found]
            refs = {n: (self.state[n].pose.p if n in self.state and self.state[n].confidence > 0
                        else self.initial[n].p if n in self.initial else None) for n in missing}
            pairs = sorted(((float(np.linalg.norm(t[:3, 3] - refs[n])), k, n) for k, (t, *_r) in enumerate(found)
                            for n in missing if refs[n] is not None))
            used_k, used_n = set(), set()
            gate = 0.05 if first else p.reacquire_radius_m
            for d, k, n in pairs:
                if k in used_k or n in used_n or d > gate:
                    continue
                if not resting[k] and not self._supported(found[k][0], [], holding.get(n, [])):
                    continue
                used_k.add(k)
                used_n.add(n)
                t, fit, _rmse, n_in = found[k]
                conf = float(min(1.0, n_in / (4.0 * p.min_points)) * fit)
                seen[n] = TrackedBlock(Pose.from_matrix(t[:3, :3], t[:3, 3]), conf, stale=False)
        for n in self.names:
            if n in seen and n in self.state and not self.state[n].stale:
                v = seen[n].pose.matrix() @ np.linalg.inv(self.state[n].pose.matrix())
                self.velocity[n] = v
            else:
                self.velocity.pop(n, None)
        self.last_cloud, self.last_owner = pts, owner
        return seen
