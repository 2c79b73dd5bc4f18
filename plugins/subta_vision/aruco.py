"""Tracker ``aruco``: markers on the block faces, seen by every camera, fused per block.

Per image: ``cv2.aruco.ArucoDetector`` (corner refinement on), then per marker
``cv2.solvePnPGeneric(..., flags=SOLVEPNP_IPPE_SQUARE)``, which returns both planar
solutions with their reprojection errors. Each solution is taken to a block pose through
the known face transform. A marker is unambiguous when the other solution reprojects
``flip_ratio`` times worse; otherwise the solution nearer the block's consensus (the
unambiguous markers, else the previous pose) is kept. Outliers are dropped, then all the
block's marker corners in all cameras refine one block pose by Gauss-Newton on the
reprojection error. Marker ids give identities: no assignment is needed.
"""

from __future__ import annotations

import math

import numpy as np

from subta.contracts import TrackedBlock, WorldState
from subta.geometry import Pose, quat_from_matrix, quat_to_matrix
from subta_vision.base import VisionTracker
from subta_vision.markers import marker_layout
from subta_vision.params import ArucoParams

__all__ = ["ArucoTracker", "detect_markers", "rodrigues"]


def rodrigues(w: np.ndarray) -> np.ndarray:
    th = float(np.linalg.norm(w))
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * kx + (1 - math.cos(th)) * (kx @ kx)


def _rot_angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = (np.trace(a.T @ b) - 1) / 2
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def _make_detector(p: ArucoParams):
    import cv2

    dic = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, p.markers.dictionary))
    dp = cv2.aruco.DetectorParameters()
    dp.cornerRefinementMethod = {
        "subpix": cv2.aruco.CORNER_REFINE_SUBPIX, "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
        "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG, "none": cv2.aruco.CORNER_REFINE_NONE}[p.corner_refinement]
    dp.cornerRefinementWinSize = 3
    dp.cornerRefinementMinAccuracy = 0.01
    dp.cornerRefinementMaxIterations = 50
    dp.minMarkerPerimeterRate = 0.01
    return cv2.aruco.ArucoDetector(dic, dp)


def detect_markers(detector, rgb: np.ndarray) -> tuple[list[np.ndarray], list[int]]:
    import cv2

    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if rgb.ndim == 3 else rgb
    corners, ids, _ = detector.detectMarkers(gray)
    if ids is None:
        return [], []
    return [c.reshape(4, 2).astype(np.float64) for c in corners], [int(i) for i in ids.ravel()]


class ArucoTracker(VisionTracker):
    def __init__(self, params: ArucoParams | None = None, source=None):
        super().__init__(params or ArucoParams(), source)

    def reset(self, ctx) -> None:
        super().reset(ctx)
        self.detector = _make_detector(self.params)
        self.faces = marker_layout(self.size, self.params.markers)
        self.last_detections: list = []  # (camera name, corners, id) of the latest images, for drawing

    def _cam(self, cam) -> tuple:
        cache = self.__dict__.setdefault("_cams", {})
        if cam.name not in cache:
            t_wc = cam.T_wc
            cache[cam.name] = (cam.K, cam.dist, t_wc, np.linalg.inv(t_wc))
        return cache[cam.name]

    def _marker_candidates(self, frame, world: WorldState):
        import cv2

        p = self.params
        cam = frame.camera
        k, dist, t_wc, _ = self._cam(cam)
        corners, ids = detect_markers(self.detector, frame.rgb)
        out = []
        for c, mid in zip(corners, ids, strict=True):
            self.last_detections.append((cam.name, c, mid))
            bi, face = divmod(mid, p.markers.ids_per_block)
            if bi >= len(self.names) or face >= 6:
                continue
            side = float(np.mean(np.linalg.norm(c - np.roll(c, 1, axis=0), axis=1)))
            if side < p.min_marker_px:
                continue
            fm = self.faces[face]
            h = fm.size_m / 2
            obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], dtype=np.float64)
            n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, c, k, dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
            if n == 0:
                continue
            errs = np.asarray(errs, dtype=float).ravel() if errs is not None else np.zeros(n)
            sols = []
            inv_bm = np.linalg.inv(fm.T_bm)
            for r, t, e in zip(rvecs, tvecs, errs, strict=False):
                t_cm = np.eye(4)
                t_cm[:3, :3] = cv2.Rodrigues(r)[0]
                t_cm[:3, 3] = np.ravel(t)
                # A marker seen from behind (normal pointing away from the camera) is impossible.
                if t_cm[2, 2] > 0:
                    continue
                sols.append((t_wc @ t_cm @ inv_bm, float(e)))
            if not sols or sols[0][1] > p.max_reproj_px:
                continue
            sols.sort(key=lambda s: s[1])
            ambiguous = len(sols) > 1 and sols[1][1] < p.flip_ratio * max(sols[0][1], 1e-3)
            out.append({"block": self.names[bi], "cam": cam, "face": face, "corners": c, "sols": sols,
                        "ambiguous": ambiguous, "side_px": side})
        return out

    def process(self, frames, world: WorldState) -> dict[str, TrackedBlock]:
        self.last_detections = []
        per_block: dict[str, list] = {}
        for f in frames:
            for cand in self._marker_candidates(f, world):
                per_block.setdefault(cand["block"], []).append(cand)
        seen = {}
        for name, cands in per_block.items():
            res = self._fuse(cands, self.state.get(name))
            if res is not None:
                seen[name] = res
        return seen

    def _fuse(self, cands: list, prev: TrackedBlock | None) -> TrackedBlock | None:
        p = self.params
        # Orientation by vote: every IPPE solution of every marker is a hypothesis; a marker supports
        # it when one of its solutions is within vote_deg. Firm markers (clear reprojection ratio) and
        # big ones weigh more; a fresh previous pose adds a vote. Small end markers often rank the
        # flipped solution first, so the ratio alone does not decide.
        vote_deg = 10.0
        sols = [(i, t[:3, :3], e) for i, c in enumerate(cands) for t, e in c["sols"]]
        owner = np.array([i for i, _, _ in sols])
        rots = np.stack([r for _, r, _ in sols])
        errs = np.array([e for _, _, e in sols])
        weights = np.array([c["side_px"] * (2.0 if not c["ambiguous"] else 1.0) for c in cands])
        cos = (np.einsum("aij,bij->ab", rots, rots) - 1) / 2
        close = cos > math.cos(math.radians(vote_deg))  # (hypothesis, solution)
        support = np.zeros((len(sols), len(cands)), dtype=bool)
        np.logical_or.at(support.T, owner, close.T)
        score = support @ weights - 1e-3 * errs
        if prev is not None and not prev.stale and prev.confidence > 0.3:
            cp = (np.einsum("aij,ij->a", rots, prev.pose.rotation) - 1) / 2
            score += np.where(cp > math.cos(math.radians(vote_deg)), 0.5 * weights.sum(), 0.0)
        best = rots[int(np.argmax(score))]
        chosen = []
        for c in cands:
            t = min(c["sols"], key=lambda s: _rot_angle_deg(s[0][:3, :3], best))[0]
            if _rot_angle_deg(t[:3, :3], best) <= p.outlier_deg:
                chosen.append((c, t))
        if not chosen:
            return None
        pose, rms, n_pts, per = self._refine(chosen)
        # Drop markers the joint pose does not explain, then refine once more.
        if pose is not None and len(chosen) > 1:
            bad = per > max(p.max_reproj_px, 3.0 * float(np.median(per)))
            if bad.any() and not bad.all():
                chosen = [ct for ct, b in zip(chosen, bad, strict=True) if not b]
                pose, rms, n_pts, per = self._refine(chosen)
        if pose is None or rms > 2 * p.max_reproj_px:
            return None
        conf = min(1.0, n_pts / 8.0) * math.exp(-rms / 2.0)
        return TrackedBlock(pose, float(conf), stale=False)

    def _refine(self, keep) -> tuple[Pose | None, float, int, np.ndarray]:
        """Block pose minimising the reprojection error of all kept marker corners in all cameras
        (Gauss-Newton, numeric Jacobian over a rotation vector and a translation)."""
        # Start: rotation = weighted mean of the marker poses, position from the biggest marker.
        w = np.array([c["side_px"] ** 2 for c, _ in keep])
        qs = [quat_from_matrix(t[:3, :3]) for _, t in keep]
        q = np.zeros(4)
        for wi, qi in zip(w, qs, strict=True):
            q += wi * (qi if np.dot(qi, qs[0]) >= 0 else -qi)
        rot = quat_to_matrix(q / np.linalg.norm(q))
        pos = keep[int(np.argmax(w))][1][:3, 3].copy()
        xb, rcw, tcw, kk, uv = [], [], [], [], []
        for c, _ in keep:
            k, _, _, t_cw = self._cam(c["cam"])
            xb.append(self.faces[c["face"]].corners_b)
            rcw.append(np.repeat(t_cw[None, :3, :3], 4, 0))
            tcw.append(np.repeat(t_cw[None, :3, 3], 4, 0))
            kk.append(np.repeat([[k[0, 0], k[1, 1], k[0, 2], k[1, 2]]], 4, 0))
            uv.append(c["corners"])
        xb, rcw, tcw, kk, uv = (np.concatenate(a) for a in (xb, rcw, tcw, kk, uv))

        def residuals(r: np.ndarray, t: np.ndarray) -> np.ndarray:
            xw = xb @ r.T + t
            xc = np.einsum("nij,nj->ni", rcw, xw) + tcw
            z = np.maximum(xc[:, 2], 1e-6)
            proj = np.stack([kk[:, 0] * xc[:, 0] / z + kk[:, 2], kk[:, 1] * xc[:, 1] / z + kk[:, 3]], 1)
            return (proj - uv).ravel()

        r_cur = residuals(rot, pos)
        for _ in range(self.params.refine_iterations):
            # Analytic Jacobian: world-frame rotation increment w (X -> exp(w) X) and translation.
            rx = xb @ rot.T
            xw = rx + pos
            xc = np.einsum("nij,nj->ni", rcw, xw) + tcw
            z = np.maximum(xc[:, 2], 1e-6)
            jp = np.zeros((len(xb), 2, 3))
            jp[:, 0, 0] = kk[:, 0] / z
            jp[:, 0, 2] = -kk[:, 0] * xc[:, 0] / z ** 2
            jp[:, 1, 1] = kk[:, 1] / z
            jp[:, 1, 2] = -kk[:, 1] * xc[:, 1] / z ** 2
            jc = np.einsum("nab,nbc->nac", jp, rcw)  # d proj / d X_world
            skew = np.zeros((len(xb), 3, 3))
            skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -rx[:, 2], rx[:, 1], -rx[:, 0]
            skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = rx[:, 2], -rx[:, 1], rx[:, 0]
            jac = np.concatenate([-np.einsum("nab,nbc->nac", jc, skew), jc], axis=2).reshape(-1, 6)
            step = -np.linalg.lstsq(jac, r_cur, rcond=None)[0]
            rot_n, pos_n = rodrigues(step[:3]) @ rot, pos + step[3:]
            r_new = residuals(rot_n, pos_n)
            if r_new @ r_new > r_cur @ r_cur:
                break
            rot, pos, r_cur = rot_n, pos_n, r_new
            if np.linalg.norm(step) < 1e-8:
                break
        per_marker = np.sqrt((r_cur.reshape(-1, 8) ** 2).mean(axis=1))
        n_pts = len(r_cur) // 2
        rms = float(np.sqrt(np.mean(r_cur ** 2))) if len(r_cur) else 0.0
        if not np.all(np.isfinite(pos)):
            return None, rms, n_pts, per_marker
        return Pose.from_matrix(rot, pos), rms, n_pts, per_marker
