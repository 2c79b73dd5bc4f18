"""Tracker ``pointcloud``: depth from every camera fused into one cloud, blocks registered by ICP.

Per update: back-project each due camera's depth (every ``stride``-th pixel) into the world,
drop the table (the known plane z = 0, or a RANSAC plane fitted at reset) and the points inside
the gripper boxes, voxel-downsample (Open3D). Each block's pose is predicted (unchanged, or
moved with the hand that holds it), every point goes to the predicted block whose surface is
nearest (within ``crop_margin_m``) - so two stacked blocks, one DBSCAN cluster, still split by
block - and one point-to-plane ICP (Open3D, Tukey loss) per block aligns its points to the box
model. A fit with too few points, a large RMSE or a large jump is rejected: the block keeps
its last pose, marked stale. Stale blocks are re-acquired from the points no block explains
(DBSCAN clusters, PCA box, ICP), assigned to the nearest stale block's last pose.

Identities: blocks are identical, so names come from tracking. At reset the robot's initial
observation (simulator) gives the names and where each named block starts; the first frame
acquires all blocks from clusters and names them by the nearest initial pose. After that only
the tracked state is used.
"""

from __future__ import annotations

import numpy as np

from subta.contracts import TrackedBlock, WorldState
from subta.geometry import Pose
from subta_vision.base import VisionTracker, gripper_boxes, points_in_boxes
from subta_vision.params import PointCloudParams

__all__ = ["PointCloudTracker", "box_model", "box_distance", "backproject"]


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
                plane: np.ndarray | None = None, min_height: float = 0.0, max_height: float = 0.5) -> np.ndarray:
    """World points of the valid depth pixels (every stride-th); with ``plane`` (n, d), only the points
    between min_height and max_height above it (tested before the points are built: cheap)."""
    z = depth[::stride, ::stride]
    if plane is None:
        ok = z > 0
        return origin + rays_w[ok] * z[ok][:, None]
    h = (rays_w @ plane[:3]) * z + (origin @ plane[:3] + plane[3])
    ok = (z > 0) & (h > min_height) & (h < max_height)
    return origin + rays_w[ok] * z[ok][:, None]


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
        self._rays = {}
        for cam in self.cams:
            t = cam.T_wc
            self._rays[cam.name] = (cam.rays(p.stride) @ t[:3, :3].T, t[:3, 3].copy())
        self.plane = np.array([0.0, 0.0, 1.0, 0.0])  # n . x + d = 0, n up
        self._plane_fitted = p.table_plane == "known"
        self.prev_ee: dict[str, np.ndarray] = {}
        self.velocity: dict[str, np.ndarray] = {}
        self.last_cloud = np.zeros((0, 3))
        self.last_owner = np.zeros(0, dtype=int)

    # --- cloud ------------------------------------------------------------------------
    def _cloud(self, frames, world: WorldState) -> np.ndarray:
        p = self.params
        parts = []
        for f in frames:
            if f.depth is None:
                continue
            rays_w, origin = self._rays[f.camera.name]
            plane = self.plane if self._plane_fitted else None
            parts.append(backproject(f.depth, rays_w, origin, p.stride, plane, p.table_clearance_m))
        pts = np.concatenate(parts) if parts else np.zeros((0, 3))
        if not self._plane_fitted and len(pts) > 500:
            pcd = self.o3d.geometry.PointCloud(self.o3d.utility.Vector3dVector(pts))
            plane, _ = pcd.segment_plane(distance_threshold=0.004, ransac_n=3, num_iterations=200)
            plane = np.asarray(plane, dtype=float)
            if plane[2] < 0:
                plane = -plane
            self.plane = plane / np.linalg.norm(plane[:3])
            self._plane_fitted = True
        height = pts @ self.plane[:3] + self.plane[3]
        keep = (height > p.table_clearance_m) & (height < 0.5)
        pts = pts[keep]
        if p.robot_mask and world.robot is not None and len(pts):
            pts = pts[~points_in_boxes(pts, gripper_boxes(world.robot))]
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

    def _predict(self, world: WorldState) -> dict[str, np.ndarray]:
        pred = {}
        ee = {h: pose.matrix() for h, pose in world.robot.ee.items()} if world.robot is not None else {}
        held = {b: h for h, b in (world.robot.grasped.items() if world.robot is not None else []) if b}
        for name, tb in self.state.items():
            t = tb.pose.matrix()
            h = held.get(name)
            if h is not None and h in self.prev_ee and h in ee:
                t = ee[h] @ np.linalg.inv(self.prev_ee[h]) @ t
            elif name in self.velocity and not tb.stale:
                t = self.velocity[name] @ t  # constant velocity (one update's motion)
            pred[name] = t
        self.prev_ee = ee
        return pred

    def _acquire(self, pts: np.ndarray) -> list[tuple[np.ndarray, float, float, int]]:
        """Block poses found in unexplained points: DBSCAN clusters, a PCA box each, then ICP."""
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
            r = vecs[:, ::-1].copy()  # longest spread -> block x
            if np.linalg.det(r) < 0:
                r[:, 2] = -r[:, 2]
            # Extents in the cluster's own principal frame (an axis-aligned box of a yawed block is
            # larger than the block's diagonal).
            lo, hi = np.percentile((c - centre) @ r, [2, 98], axis=0)
            if np.any(hi - lo > dims + 0.02):  # more than one block (e.g. a stack): not acquired here
                continue
            best = None
            for flip in (np.diag([1, 1, 1]), np.diag([1, -1, -1]), np.diag([-1, 1, -1])):
                init = np.eye(4)
                init[:3, :3] = r @ flip
                # The visible surface is biased toward the cameras: start the centre half a height lower.
                init[:3, 3] = centre - init[:3, 2] * 0.0
                t, fit, rmse, n_in = self._icp(c, init, 0.02, iters=30)
                t, fit, rmse, n_in = self._icp(c, t, p.max_corr_m)
                if best is None or (fit, -rmse) > (best[1], -best[2]):
                    best = (t, fit, rmse, n_in)
            if best is not None and best[1] > 0.6 and best[2] < p.max_rmse_m:
                found.append(best)
        return found

    def process(self, frames, world: WorldState) -> dict[str, TrackedBlock]:
        p = self.params
        pts = self._cloud(frames, world)
        pred = self._predict(world)
        seen: dict[str, TrackedBlock] = {}
        names = [n for n in self.names if n in pred and self.state[n].confidence > 0]
        owner = np.full(len(pts), -1)
        if names and len(pts):
            dist = np.empty((len(pts), len(names)))
            for j, n in enumerate(names):
                t = pred[n]
                dist[:, j] = box_distance((pts - t[:3, 3]) @ t[:3, :3], self.half)
            j_best = dist.argmin(axis=1)
            near = dist[np.arange(len(pts)), j_best] < p.crop_margin_m
            owner[near] = j_best[near]
            for j, n in enumerate(names):
                own = pts[owner == j]
                if len(own) < p.min_points:
                    continue
                # Coarse then fine: the coarse pass catches motion the prediction missed.
                t, *_r = self._icp(own, pred[n], 2.0 * p.max_corr_m, iters=max(3, p.icp_iterations // 2))
                t, fit, rmse, n_in = self._icp(own, t, p.max_corr_m)
                jump = np.linalg.norm(t[:3, 3] - pred[n][:3, 3])
                if n_in < p.min_points or rmse > p.max_rmse_m or jump > p.max_jump_m:
                    continue
                conf = float(min(1.0, n_in / (4.0 * p.min_points)) * fit)
                seen[n] = TrackedBlock(Pose.from_matrix(t[:3, :3], t[:3, 3]), conf, stale=False)
        # Moved predictions of held blocks count even when the fingers hide them.
        for n in names:
            if n not in seen and not np.allclose(pred[n], self.state[n].pose.matrix()):
                prev = self.state[n]
                self.state[n] = TrackedBlock(Pose.from_matrix(pred[n][:3, :3], pred[n][:3, 3]), prev.confidence,
                                             prev.stale)
        missing = [n for n in self.names if n not in seen]
        first = not self.state
        if missing and (first or self.n_updates % p.reacquire_every == 0):
            free = pts[owner < 0]
            found = self._acquire(free)
            refs = {n: (self.state[n].pose.p if n in self.state and self.state[n].confidence > 0
                        else self.initial[n].p if n in self.initial else None) for n in missing}
            pairs = sorted(((float(np.linalg.norm(t[:3, 3] - refs[n])), k, n) for k, (t, *_r) in enumerate(found)
                            for n in missing if refs[n] is not None))
            used_k, used_n = set(), set()
            gate = 0.05 if first else p.reacquire_radius_m
            for d, k, n in pairs:
                if k in used_k or n in used_n or d > gate:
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
