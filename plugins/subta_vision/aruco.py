"""Tracker ``aruco``: markers on the block faces, seen by every camera, fused per block.

Per image: ``cv2.aruco.ArucoDetector`` (sub-pixel corner refinement; on most updates only in
rectangles around the predicted blocks), then each marker's corners re-estimated from lines
fitted to its four outer edges (:func:`refine_edges`). A block with a fresh pose is refined from
its prediction by Gauss-Newton over all corners of all its markers in all cameras at once (no
per-marker pose, so no planar flip). Otherwise per marker ``cv2.solvePnPGeneric(...,
flags=SOLVEPNP_IPPE_SQUARE)`` gives both planar solutions with their reprojection errors, each
taken to a block pose through the known face transform; the orientation is chosen by a vote over
all solutions (firm and big markers and the previous pose weigh more), outliers dropped, then the
same joint refinement. Marker ids give identities: no assignment is needed.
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


def _make_detector(p: ArucoParams, windows: tuple[int, int] | None = None):
    """cv2.aruco detector; ``windows`` (min, max) adaptive-threshold window sizes (step 10), else
    OpenCV's default (3, 23): three thresholdings."""
    import cv2

    dic = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, p.markers.dictionary))
    dp = cv2.aruco.DetectorParameters()
    dp.cornerRefinementMethod = {
        "subpix": cv2.aruco.CORNER_REFINE_SUBPIX, "edges": cv2.aruco.CORNER_REFINE_SUBPIX,
        "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
        "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG, "none": cv2.aruco.CORNER_REFINE_NONE}[p.corner_refinement]
    dp.cornerRefinementWinSize = 3
    dp.cornerRefinementMinAccuracy = 0.01
    dp.cornerRefinementMaxIterations = 50
    dp.minMarkerPerimeterRate = 0.01
    if windows is not None:
        dp.adaptiveThreshWinSizeMin, dp.adaptiveThreshWinSizeMax = windows
        dp.adaptiveThreshWinSizeStep = 10
    return cv2.aruco.ArucoDetector(dic, dp)


def detect_markers(detector, rgb: np.ndarray, edges: bool = False, passes: int = 2,
                   rois: list[tuple[int, int, int, int]] | None = None) -> tuple[list[np.ndarray], list[int]]:
    """Marker corners (OpenCV order) and ids; ``edges``: corners re-estimated from the fitted outer
    edge lines (:func:`refine_edges`, ``passes`` times); ``rois``: search only these image rectangles
    (x0, y0, x1, y1) instead of the whole image (a marker found in two keeps the first)."""
    import cv2

    gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if rgb.ndim == 3 else rgb
    out, out_ids = [], []
    for x0, y0, x1, y1 in rois if rois is not None else [(0, 0, gray.shape[1], gray.shape[0])]:
        corners, ids, _ = detector.detectMarkers(gray[y0:y1, x0:x1])
        if ids is None:
            continue
        for c, i in zip(corners, ids.ravel(), strict=True):
            if int(i) not in out_ids:
                out.append(c.reshape(4, 2).astype(np.float64) + (x0, y0))
                out_ids.append(int(i))
    if edges and out:
        for _ in range(passes):
            out = refine_edges(gray, out)
    return out, out_ids


def _gray(rgb: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY) if rgb.ndim == 3 else rgb


def _line_fit(q: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares lines through the masked points of each group: q (..., n, 2), m (..., n) bool.
    Returns the centroid (..., 2), unit normal (..., 2) and point count (...)."""
    w = m.astype(np.float64)
    cnt = w.sum(axis=-1)
    cen = (q * w[..., None]).sum(axis=-2) / np.maximum(cnt, 1)[..., None]
    d = (q - cen[..., None, :]) * w[..., None]
    sxx, syy, sxy = (d[..., 0] ** 2).sum(-1), (d[..., 1] ** 2).sum(-1), (d[..., 0] * d[..., 1]).sum(-1)
    # Direction of the line: the major axis; normal = minor axis of the 2x2 scatter.
    theta = 0.5 * np.arctan2(2 * sxy, sxx - syy)
    nrm = np.stack([-np.sin(theta), np.cos(theta)], axis=-1)
    return cen, nrm, cnt


def refine_edges(gray, corners: list, reach_px: float = 1.5, samples: int = 16,
                 offsets: int = 13) -> list:
    """Marker corners (each (4, 2)) as intersections of lines fitted to the markers' outer edges.

    ``gray`` one image and ``corners`` its markers, or a list of images and a list (one per image)
    of their markers' corners: one pass over all of them (less per-call overhead).

    Along each edge (its middle 70 %, away from the corners) ``samples`` intensity profiles across
    the edge are read (bilinear, one ``cv2.remap`` for all markers); on each profile the edge is
    where the intensity crosses halfway between the dark border inside and the white margin
    outside. A line is fitted to these points per edge (least squares, then again without the points
    further than 3 sd), and adjacent lines are intersected. This uses the whole edge rather than the
    few pixels a corner window sees. A corner keeps its input value where an edge has fewer than
    4 good profiles or the intersection moves it by more than 2 px.
    """
    import cv2

    single = isinstance(gray, np.ndarray)
    grays, per_image = ([gray], [corners]) if single else (list(gray), list(corners))
    counts = [len(x) for x in per_image]
    if not sum(counts):
        return [] if single else [[] for _ in per_image]
    c = np.stack([np.asarray(x, dtype=np.float64) for cs in per_image for x in cs])  # (M, 4, 2)
    a, b = c, np.roll(c, -1, axis=1)  # edge i: corner i -> corner i+1
    length = np.linalg.norm(b - a, axis=-1)  # (M, 4)
    e = (b - a) / np.maximum(length, 1e-9)[..., None]
    nrm = np.stack([-e[..., 1], e[..., 0]], axis=-1)
    centre = c.mean(axis=1, keepdims=True)
    flip = np.sum(((a + b) / 2 - centre) * nrm, axis=-1) < 0
    nrm[flip] *= -1  # outward
    side = length.mean(axis=1)  # (M,)
    reach = np.minimum(reach_px, side / 8.0)
    offs = reach[:, None] * np.linspace(-1.0, 1.0, offsets)[None]  # (M, no)
    s = np.linspace(0.15, 0.85, samples)  # fraction along the edge
    base = a[:, :, None, :] + (s[None, None, :, None] * length[..., None, None]) * e[:, :, None, :]  # (M,4,ns,2)
    pts = base[..., None, :] + offs[:, None, None, :, None] * nrm[:, :, None, None, :]  # (M,4,ns,no,2)
    prof = np.empty(pts.shape[:-1])
    i0 = 0
    for g, n in zip(grays, counts, strict=True):
        if n:
            flat = pts[i0:i0 + n].reshape(-1, offsets, 2).astype(np.float32)
            prof[i0:i0 + n] = cv2.remap(g, flat[..., 0], flat[..., 1], cv2.INTER_LINEAR,
                                        borderMode=cv2.BORDER_REPLICATE).reshape(prof[i0:i0 + n].shape)
        i0 += n
    inner, outer = prof[..., :3].mean(axis=-1), prof[..., -3:].mean(axis=-1)
    mid = (inner + outer) / 2
    above = prof >= mid[..., None]
    k = np.argmax(above, axis=-1)  # first sample at or above halfway, going outward
    kk = np.maximum(k, 1)
    p0 = np.take_along_axis(prof, (kk - 1)[..., None], axis=-1)[..., 0]
    p1 = np.take_along_axis(prof, kk[..., None], axis=-1)[..., 0]
    good = (outer - inner > 30) & (k > 0)
    frac = np.clip((mid - p0) / np.maximum(p1 - p0, 1e-9), 0.0, 1.0)
    step = offs[:, 1] - offs[:, 0]
    off = np.take_along_axis(np.broadcast_to(offs[:, None, None, :], prof.shape), (kk - 1)[..., None],
                             axis=-1)[..., 0] + step[:, None, None] * frac
    q = base + off[..., None] * nrm[:, :, None, :]  # (M, 4, ns, 2) edge points
    cen, ln, cnt = _line_fit(q, good)
    resid = np.abs(np.sum((q - cen[..., None, :]) * ln[..., None, :], axis=-1))
    sd = np.sqrt((resid ** 2 * good).sum(-1) / np.maximum(cnt, 1))
    good2 = good & (resid <= np.maximum(3.0 * sd, 0.3)[..., None])
    cen2, ln2, cnt2 = _line_fit(q, good2)
    ok2 = cnt2 >= 4
    cen, ln, cnt = np.where(ok2[..., None], cen2, cen), np.where(ok2[..., None], ln2, ln), np.where(ok2, cnt2, cnt)
    # Corner i: edge i-1 meets edge i.
    l0n, l0c = np.roll(ln, 1, axis=1), np.roll(cen, 1, axis=1)
    mat = np.stack([l0n, ln], axis=-2)  # (M, 4, 2, 2)
    rhs = np.stack([np.sum(l0n * l0c, -1), np.sum(ln * cen, -1)], axis=-1)
    det = np.linalg.det(mat)
    valid = (np.abs(det) > 1e-6) & (cnt >= 4) & (np.roll(cnt, 1, axis=1) >= 4)
    mat[~valid] = np.eye(2)
    p = np.linalg.solve(mat, rhs[..., None])[..., 0]
    valid &= np.linalg.norm(p - c, axis=-1) < 2.0
    out = list(np.where(valid[..., None], p, c))
    if single:
        return out
    ends = np.cumsum(counts)
    return [out[e - n:e] for e, n in zip(ends, counts, strict=True)]


class ArucoTracker(VisionTracker):
    def __init__(self, params: ArucoParams | None = None, source=None):
        super().__init__(params or ArucoParams(), source)

    def reset(self, ctx) -> None:
        super().reset(ctx)
        self.detector = _make_detector(self.params)
        self.roi_detector = _make_detector(self.params, tuple(self.params.roi_threshold_windows))
        self.faces = marker_layout(self.size, self.params.markers)
        self.last_detections: list = []  # (camera name, corners, id) of the latest images, for drawing
        self._inv_bm = [np.linalg.inv(fm.T_bm) for fm in self.faces]
        half = np.asarray(self.size) / 2
        self._box_corners = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]) * half

    def _cam(self, cam) -> tuple:
        cache = self.__dict__.setdefault("_cams", {})
        if cam.name not in cache:
            t_wc = cam.T_wc
            cache[cam.name] = (cam.K, cam.dist, t_wc, np.linalg.inv(t_wc))
        return cache[cam.name]

    def _rois(self, cam, pred: dict[str, np.ndarray]) -> list[tuple[int, int, int, int]] | None:
        """Image rectangles around the predicted blocks (merged where they overlap); None = whole image."""
        k, _, _, t_cw = self._cam(cam)
        m = self.params.roi_margin_px
        rects = []
        for t in pred.values():
            xc = (self._box_corners @ t[:3, :3].T + t[:3, 3]) @ t_cw[:3, :3].T + t_cw[:3, 3]
            if np.any(xc[:, 2] < 0.05):
                return None
            u = k[0, 0] * xc[:, 0] / xc[:, 2] + k[0, 2]
            v = k[1, 1] * xc[:, 1] / xc[:, 2] + k[1, 2]
            r = [max(0, int(u.min() - m)), max(0, int(v.min() - m)), min(cam.width, int(u.max() + m) + 1),
                 min(cam.height, int(v.max() + m) + 1)]
            if r[2] - r[0] >= 8 and r[3] - r[1] >= 8:
                rects.append(r)
        merged = True
        while merged and len(rects) > 1:
            merged = False
            for i in range(len(rects)):
                for j in range(i + 1, len(rects)):
                    a, b = rects[i], rects[j]
                    if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
                        rects[i] = [min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])]
                        del rects[j]
                        merged = True
                        break
                if merged:
                    break
        return [tuple(r) for r in rects]

    def _marker_candidates(self, frames, rois: dict) -> list[dict]:
        """Detected markers of all frames (edge refinement batched over the images)."""
        p = self.params
        grays = [_gray(f.rgb) for f in frames]
        found = []
        for f, g in zip(frames, grays, strict=True):
            r = rois.get(f.camera.name)
            found.append(detect_markers(self.detector if r is None else self.roi_detector, g, rois=r))
        corners = [c for c, _ in found]
        if p.corner_refinement == "edges":
            for _ in range(p.edge_passes):
                corners = refine_edges(grays, corners)
        out = []
        for f, cs, (_, ids) in zip(frames, corners, found, strict=True):
            out += self._candidates(f.camera, cs, ids)
        return out

    def _candidates(self, cam, corners, ids) -> list[dict]:
        p = self.params
        out = []
        for c, mid in zip(corners, ids, strict=True):
            self.last_detections.append((cam.name, c, mid))
            bi, face = divmod(mid, p.markers.ids_per_block)
            if bi >= len(self.names) or face >= 6:
                continue
            side = float(np.mean(np.linalg.norm(c - np.roll(c, 1, axis=0), axis=1)))
            if side < p.min_marker_px:
                continue
            out.append({"block": self.names[bi], "cam": cam, "face": face, "corners": c, "side_px": side})
        return out

    def _ippe(self, cand: dict) -> bool:
        """Both IPPE_SQUARE solutions of one marker as block poses (cand['sols'], best first); False when
        no plausible solution reprojects within max_reproj_px."""
        import cv2

        if "sols" in cand:
            return bool(cand["sols"])
        p = self.params
        k, dist, t_wc, _ = self._cam(cand["cam"])
        fm = self.faces[cand["face"]]
        h = fm.size_m / 2
        obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], dtype=np.float64)
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, cand["corners"], k, dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if not n:
            rvecs, tvecs = (), ()
        errs = np.asarray(errs, dtype=float).ravel() if errs is not None and n else np.zeros(n)
        sols = []
        inv_bm = self._inv_bm[cand["face"]]
        for r, t, e in zip(rvecs, tvecs, errs, strict=False):
            t_cm = np.eye(4)
            t_cm[:3, :3] = cv2.Rodrigues(r)[0]
            t_cm[:3, 3] = np.ravel(t)
            # A marker seen from behind (normal pointing away from the camera) is impossible.
            if t_cm[2, 2] > 0:
                continue
            sols.append((t_wc @ t_cm @ inv_bm, float(e)))
        sols.sort(key=lambda s: s[1])
        if not sols or sols[0][1] > p.max_reproj_px:
            sols = []
        cand["sols"] = sols
        cand["ambiguous"] = len(sols) > 1 and sols[1][1] < p.flip_ratio * max(sols[0][1], 1e-3)
        return bool(sols)

    def process(self, frames, world: WorldState) -> dict[str, TrackedBlock]:
        p = self.params
        self.last_detections = []
        pred = self._predict(world)
        full = (not p.roi_detection or len(self.state) < len(self.names) or any(tb.stale for tb in self.state.values())
                and self.n_updates % p.reacquire_every == 0 or self.n_updates % p.full_every == 0)
        per_block: dict[str, list] = {}
        rois = {} if full else {f.camera.name: self._rois(f.camera, pred) for f in frames}
        for cand in self._marker_candidates(frames, rois):
            per_block.setdefault(cand["block"], []).append(cand)
        seen = {}
        for name, cands in per_block.items():
            res = self._fuse(cands, self.state.get(name), pred.get(name))
            if res is not None:
                seen[name] = res
        return seen

    def _fuse(self, cands: list, prev: TrackedBlock | None, pred: np.ndarray | None) -> TrackedBlock | None:
        p = self.params
        # Tracking: a block with a fresh pose is refined from its prediction over all its markers at
        # once (no per-marker pose, so no planar flip to resolve); accepted when the joint fit explains
        # the markers and stays near the prediction, else the block goes through acquisition below.
        if pred is not None and prev is not None and not prev.stale and prev.confidence > 0.3:
            got = self._fit([(c, None) for c in cands], init=pred)
            if got is not None:
                pose = got.pose.matrix()
                moved = float(np.linalg.norm(pose[:3, 3] - pred[:3, 3]))
                turned = _rot_angle_deg(pose[:3, :3], pred[:3, :3])
                if moved < p.track_gate_m and turned < p.track_gate_deg:
                    return got
        cands = [c for c in cands if self._ippe(c)]
        if not cands:
            return None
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
        best = int(np.argmax(score))
        # Each marker keeps its solution nearest the winner (cos of the angle from the same matrix).
        chosen = []
        cos_min = math.cos(math.radians(p.outlier_deg))
        for i, c in enumerate(cands):
            js = np.flatnonzero(owner == i)
            j = js[int(np.argmax(cos[best, js]))]
            if cos[best, j] >= cos_min:
                chosen.append((c, c["sols"][j - js[0]][0]))
        if not chosen:
            return None
        return self._fit(chosen)

    def _fit(self, chosen: list, init: np.ndarray | None = None) -> TrackedBlock | None:
        """Joint refinement over the chosen markers; markers it does not explain are dropped and it is
        refined again. None when the fit is poor."""
        p = self.params
        pose, rms, n_pts, per = self._refine(chosen, init)
        if pose is not None and len(chosen) > 1:
            bad = per > max(p.max_reproj_px, 3.0 * float(np.median(per)))
            if bad.any() and not bad.all():
                chosen = [ct for ct, b in zip(chosen, bad, strict=True) if not b]
                pose, rms, n_pts, per = self._refine(chosen, pose.matrix())
        if pose is None or rms > (p.max_reproj_px if init is not None else 2 * p.max_reproj_px):
            return None
        conf = min(1.0, n_pts / 8.0) * math.exp(-rms / 2.0)
        return TrackedBlock(pose, float(conf), stale=False)

    def _refine(self, keep, init: np.ndarray | None = None) -> tuple[Pose | None, float, int, np.ndarray]:
        """Block pose minimising the reprojection error of all kept marker corners in all cameras
        (Gauss-Newton, analytic Jacobian over a world rotation increment and a translation), from
        ``init`` or from the markers' own poses."""
        if init is not None:
            rot, pos = init[:3, :3].copy(), init[:3, 3].copy()
        else:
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
            h = jac.T @ jac
            h[np.diag_indices(6)] += 1e-9 * np.trace(h)
            step = -np.linalg.solve(h, jac.T @ r_cur)
            rot_n, pos_n = rodrigues(step[:3]) @ rot, pos + step[3:]
            r_new = residuals(rot_n, pos_n)
            if r_new @ r_new > r_cur @ r_cur:
                break
            rot, pos, r_cur = rot_n, pos_n, r_new
            if np.linalg.norm(step) < 1e-6:
                break
        per_marker = np.sqrt((r_cur.reshape(-1, 8) ** 2).mean(axis=1))
        n_pts = len(r_cur) // 2
        rms = float(np.sqrt(np.mean(r_cur ** 2))) if len(r_cur) else 0.0
        if not np.all(np.isfinite(pos)):
            return None, rms, n_pts, per_marker
        return Pose.from_matrix(rot, pos), rms, n_pts, per_marker
