"""Vision trackers: cameras, depth conversion, marker textures, ArUco and point-cloud tracking."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

PLUGINS = str(Path(__file__).resolve().parents[2] / "plugins")
try:
    import subta_vision  # noqa: F401
except ImportError:  # the editable install does not know the package yet
    sys.path.insert(0, PLUGINS)

from subta.contracts import RobotObservation, SessionContext, WorldState  # noqa: E402
from subta.errors import UserError  # noqa: E402
from subta.geometry import Pose, quat_from_rpy  # noqa: E402
from subta.metrics import box_angle_deg  # noqa: E402
from subta_vision.cameras import CameraModel, buffer_from_depth, depth_from_buffer, load_calibration  # noqa: E402

SIZE = (0.15, 0.05, 0.03)


def test_import_is_light():
    code = ("import sys, subta_vision, subta_vision.params, subta_vision.cameras, subta_vision.cli;"
            "subta_vision.subta_register_components(lambda *a, **k: None);"
            "bad=[m for m in ('cv2','open3d','pybullet') if m in sys.modules]; print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", f"import sys; sys.path.insert(0, {PLUGINS!r}); " + code],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stdout + r.stderr


def test_depth_buffer_round_trip():
    near, far = 0.1, 3.0
    z = np.linspace(0.15, 2.9, 50)
    buf = buffer_from_depth(z, near, far)
    assert np.all((buf > 0) & (buf < 1))
    assert np.allclose(depth_from_buffer(buf, near, far), z, atol=1e-9)
    assert depth_from_buffer(np.array([0.0, 1.0]), near, far) == pytest.approx([near, far])


def test_camera_projection_matches_pybullet_conventions():
    cam = CameraModel(eye_m=(0.3, -0.2, 0.5), target_m=(0, 0.4, 0), width=64, height=48, fov_deg=60)
    uv, z = cam.project(np.array(cam.target_m)[None])
    assert uv[0] == pytest.approx([(64 - 1) / 2, (48 - 1) / 2])
    assert z[0] == pytest.approx(np.linalg.norm(np.subtract(cam.target_m, cam.eye_m)))


def test_bad_calibration_file_names_file_and_field(tmp_path):
    f = tmp_path / "rig.yaml"
    f.write_text("cameras:\n  - name: a\n    width: -3\n    eye_m: [0, 0, 1]\n    target_m: [0, 0, 0]\n")
    with pytest.raises(UserError) as e:
        load_calibration(f)
    assert "rig.yaml" in str(e.value) and "cameras[0].width" in str(e.value)
    f.write_text("cameras: [{name: a, fx: 500}]\n")  # no extrinsics
    with pytest.raises(UserError, match="rig.yaml"):
        load_calibration(f)
    g = tmp_path / "rig.json"
    g.write_text("{not json")
    with pytest.raises(UserError, match="rig.json"):
        load_calibration(g)
    with pytest.raises(UserError, match="missing.yaml"):
        load_calibration(tmp_path / "missing.yaml")


# --- simulated scenes -------------------------------------------------------------------------------------
pb = pytest.importorskip("pybullet")
cv2 = pytest.importorskip("cv2")


class _Scene:
    """A bare pybullet table with blocks moved kinematically, posing as the robot for the trackers."""

    def __init__(self, poses: dict[str, Pose]):
        self.cid = pb.connect(pb.DIRECT)
        kw = {"physicsClientId": self.cid}
        tv = pb.createVisualShape(pb.GEOM_BOX, halfExtents=[0.5, 0.4, 0.01], rgbaColor=[0.55, 0.45, 0.35, 1], **kw)
        pb.createMultiBody(0, -1, tv, [0, 0.5, -0.01], **kw)
        half = [s / 2 for s in SIZE]
        bv = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=[0.8, 0.62, 0.4, 1], **kw)
        bc = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half, **kw)
        self.bodies = {n: pb.createMultiBody(0.1, bc, bv, list(p.position), list(p.quaternion), **kw)
                       for n, p in poses.items()}

    physics_client = property(lambda self: self.cid)
    block_body_ids = property(lambda self: dict(self.bodies))

    def move(self, name: str, pose: Pose) -> None:
        pb.resetBasePositionAndOrientation(self.bodies[name], list(pose.position), list(pose.quaternion),
                                           physicsClientId=self.cid)

    def observe(self) -> RobotObservation:
        blocks = {}
        for n, b in self.bodies.items():
            p, q = pb.getBasePositionAndOrientation(b, physicsClientId=self.cid)
            blocks[n] = Pose(tuple(p), tuple(q))
        return RobotObservation(ee={}, gripper_width_m={}, joints={}, grasped={}, blocks=blocks)

    def close(self):
        pb.disconnect(physicsClientId=self.cid)


def _ctx(scene) -> SessionContext:
    task = SimpleNamespace(size_m=SIZE, n_blocks=len(scene.bodies))
    return SessionContext(task=task, mode="m1", seed=0, rate_hz=20.0, retarget=None, robot=scene)


def _small_rig(width=320, height=240):
    common = {"width": width, "height": height, "fov_deg": 50.0, "rate_hz": 20.0}
    return [CameraModel(name="l", eye_m=(-0.25, 0.75, 0.33), target_m=(0.0, 0.45, 0.0), **common),
            CameraModel(name="r", eye_m=(0.25, 0.75, 0.33), target_m=(0.0, 0.45, 0.0), **common),
            CameraModel(name="t", eye_m=(0.0, 0.2, 0.40), target_m=(0.0, 0.45, 0.0), **common)]


def _flat(x, y, yaw=0.0, z=SIZE[2] / 2) -> Pose:
    return Pose((x, y, z), tuple(quat_from_rpy(0.0, 0.0, yaw)))


def test_marker_texture_decodes():
    from subta_vision.aruco import _make_detector, detect_markers
    from subta_vision.markers import MarkerLayout
    from subta_vision.params import ArucoParams
    from subta_vision.sources import RenderScene, SimCameraSource

    scene = _Scene({"b0": _flat(-0.05, 0.45, 0.3), "b1": _flat(0.06, 0.47, -0.2)})
    try:
        rs = RenderScene(scene.cid, scene.bodies, SIZE, MarkerLayout(), renderer="tiny")
        cam = CameraModel(name="c", eye_m=(0.0, 0.72, 0.30), target_m=(0.0, 0.46, 0.0), width=400, height=300,
                          fov_deg=50)
        frame = SimCameraSource([cam], rs).render(cam)
        _, ids = detect_markers(_make_detector(ArucoParams()), frame.rgb)
        # Top faces (face 4) of both blocks and their +y sides (face 2) face this camera.
        assert {4, 10} <= set(ids), ids
        assert set(ids) <= {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11}
        d = frame.depth[frame.depth > 0]
        assert d.min() > 0.25 and d.max() < 0.9
        rs.close()
    finally:
        scene.close()


def test_aruco_pose_of_static_block():
    from subta_vision.aruco import ArucoTracker
    from subta_vision.params import ArucoParams

    truth = {"b0": _flat(-0.04, 0.44, 0.4), "b1": _flat(0.07, 0.48, -0.3)}
    scene = _Scene(truth)
    try:
        tr = ArucoTracker(ArucoParams(cameras=_small_rig(480, 360), renderer="tiny"))
        tr.reset(_ctx(scene))
        out = tr.update(WorldState(tick=0, t_s=0.0, robot=scene.observe()))
        for n, g in truth.items():
            assert not out[n].stale and out[n].confidence > 0.3
            assert np.linalg.norm(out[n].pose.p - g.p) < 0.004
            assert box_angle_deg(out[n].pose, g) < 3.0
        tr.close()
    finally:
        scene.close()


def _run_pointcloud(scene, path, ticks, **kw):
    from subta_vision.params import PointCloudParams
    from subta_vision.pointcloud import PointCloudTracker

    tr = PointCloudTracker(PointCloudParams(cameras=_small_rig(), renderer="tiny", stride=2, **kw))
    tr.reset(_ctx(scene))
    worst, swaps = 0.0, 0
    for k in range(ticks):
        for n, pose in path(k).items():
            scene.move(n, pose)
        obs = scene.observe()
        out = tr.update(WorldState(tick=k, t_s=k / 20.0, robot=obs))
        for n, g in obs.blocks.items():
            err = float(np.linalg.norm(out[n].pose.p - g.p))
            worst = max(worst, err)
            others = [float(np.linalg.norm(out[n].pose.p - h.p)) for m, h in obs.blocks.items() if m != n]
            swaps += int(bool(others) and min(others) < err)
    tr.close()
    return worst, swaps


def test_pointcloud_keeps_identities_when_blocks_swap_slowly():
    pytest.importorskip("open3d")
    a0, b0 = np.array([-0.06, 0.45]), np.array([0.06, 0.45])
    ticks = 40

    def path(k):
        th = math.pi * k / (ticks - 1)  # both blocks go half way round a circle: they end swapped
        c, r = (a0 + b0) / 2, 0.12
        pa = c + r * np.array([-math.cos(th), math.sin(th)])
        pb_ = c + r * np.array([math.cos(th), -math.sin(th)])
        return {"b0": _flat(*pa, th), "b1": _flat(*pb_, th)}

    scene = _Scene(path(0))
    try:
        worst, swaps = _run_pointcloud(scene, path, ticks)
    finally:
        scene.close()
    assert swaps == 0
    assert worst < 0.004


@pytest.mark.parametrize("icp", ["box", "open3d"])
def test_pointcloud_follows_a_lifted_block_onto_a_stack(icp):
    pytest.importorskip("open3d")
    base = _flat(0.05, 0.46, 0.2)
    start = np.array([-0.14, 0.40, SIZE[2] / 2])
    top = np.array([0.05, 0.46, SIZE[2] * 1.5])
    ticks = 30

    def path(k):
        s = k / (ticks - 1)
        p = start + (top - start) * s
        p[2] += 0.06 * math.sin(math.pi * s)  # lifted, carried over, set down on the other block
        return {"b0": Pose(tuple(p), tuple(quat_from_rpy(0.0, 0.0, 0.2 * s))), "b1": base}

    scene = _Scene(path(0))
    try:
        worst, swaps = _run_pointcloud(scene, path, ticks, icp=icp)
    finally:
        scene.close()
    assert swaps == 0
    assert worst < 0.006


def test_pointcloud_acquires_two_stacked_blocks():
    """Two crossed stacked blocks form one DBSCAN cluster: acquisition splits it from the top down."""
    pytest.importorskip("open3d")
    truth = {"b0": _flat(0.02, 0.46, 0.3), "b1": _flat(0.02, 0.46, 1.6, z=SIZE[2] * 1.5),
             "b2": _flat(-0.12, 0.40, -0.2)}
    scene = _Scene(truth)
    try:
        from subta_vision.params import PointCloudParams
        from subta_vision.pointcloud import PointCloudTracker

        tr = PointCloudTracker(PointCloudParams(cameras=_small_rig(), renderer="tiny", stride=2))
        tr.reset(_ctx(scene))
        out = tr.update(WorldState(tick=0, t_s=0.0, robot=scene.observe()))
        for n, g in truth.items():
            assert not out[n].stale, n
            assert np.linalg.norm(out[n].pose.p - g.p) < 0.004, n
            assert box_angle_deg(out[n].pose, g) < 3.0, n
        # The plausibility gate of acquisition: on the table, on a block or near a hand; not floating.
        base = truth["b0"].matrix()
        floating = _flat(0.2, 0.5, 0.0, z=0.12).matrix()
        assert tr._supported(truth["b2"].matrix(), [], [])
        assert tr._supported(truth["b1"].matrix(), [base], [])
        assert not tr._supported(floating, [base], [])
        assert tr._supported(floating, [base], [np.array([0.2, 0.5, 0.2])])
        tr.close()
    finally:
        scene.close()


def test_box_icp_converges_from_an_offset_start():
    from subta_vision.pointcloud import box_icp

    rng = np.random.default_rng(3)
    half = np.asarray(SIZE) / 2
    # Points on the top face and two side faces (what the cameras see), 1 mm noise.
    pts = []
    for axis, sign in ((2, 1.0), (0, 1.0), (1, -1.0)):
        q = rng.uniform(-half, half, (400, 3))
        q[:, axis] = sign * half[axis]
        pts.append(q)
    q = np.concatenate(pts) + rng.normal(0, 0.001, (1200, 3))
    truth = Pose((0.1, 0.45, 0.015), tuple(quat_from_rpy(0.0, 0.0, 0.4))).matrix()
    world = q @ truth[:3, :3].T + truth[:3, 3]
    init = Pose((0.104, 0.447, 0.017), tuple(quat_from_rpy(0.02, -0.02, 0.45))).matrix()
    t, fit, rmse, n_in, iters = box_icp(world, init, half, [(0.016, 4), (0.008, 4), (0.006, 12)], 0.008, coarse=2)
    assert np.linalg.norm(t[:3, 3] - truth[:3, 3]) < 0.0005
    got = Pose.from_matrix(t[:3, :3], t[:3, 3])
    assert box_angle_deg(got, Pose.from_matrix(truth[:3, :3], truth[:3, 3])) < 0.6
    assert fit > 0.95 and rmse < 0.0015 and iters <= 20


def test_edge_lines_refine_marker_corners():
    """A marker drawn with a known homography (4x supersampled): corners from the fitted edge lines
    are closer to the truth than the detector's."""
    from subta_vision.aruco import _make_detector, detect_markers
    from subta_vision.params import ArucoParams

    dic = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    mk = cv2.aruco.generateImageMarker(dic, 7, 240, borderBits=1)
    src = np.full((360, 360), 255, np.uint8)
    src[60:300, 60:300] = mk
    truth = np.array([[41.3, 37.8], [88.6, 43.1], [84.2, 91.7], [36.9, 85.4]])  # marker corners, TL TR BR BL
    s = 4
    h = cv2.getPerspectiveTransform(np.float32([[60, 60], [300, 60], [300, 300], [60, 300]]) - 0.5,
                                    np.float32((truth + 0.5) * s - 0.5))
    big = cv2.warpPerspective(src, h, (130 * s, 130 * s), flags=cv2.INTER_LINEAR, borderValue=255)
    img = cv2.resize(big, (130, 130), interpolation=cv2.INTER_AREA)
    det = _make_detector(ArucoParams(corner_refinement="subpix"))
    raw, ids = detect_markers(det, img)
    fine, ids2 = detect_markers(det, img, edges=True)
    assert ids == [7] and ids2 == [7]
    e_raw = np.linalg.norm(raw[0] - truth, axis=1).max()
    e_fine = np.linalg.norm(fine[0] - truth, axis=1).max()
    assert e_fine < 0.15, (e_raw, e_fine)
    assert e_fine <= e_raw + 1e-9


def test_aruco_tracks_a_moving_block_with_roi_detection():
    from subta_vision.aruco import ArucoTracker
    from subta_vision.params import ArucoParams

    def path(k):
        return {"b0": _flat(-0.06 + 0.008 * k, 0.44, 0.3 + 0.03 * k), "b1": _flat(0.07, 0.48, -0.3)}

    scene = _Scene(path(0))
    try:
        tr = ArucoTracker(ArucoParams(cameras=_small_rig(480, 360), renderer="tiny", full_every=10))
        tr.reset(_ctx(scene))
        calls = []
        orig = tr._rois
        tr._rois = lambda cam, pred: calls.append(cam.name) or orig(cam, pred)
        for k in range(8):
            for n, pose in path(k).items():
                scene.move(n, pose)
            obs = scene.observe()
            out = tr.update(WorldState(tick=k, t_s=k / 20.0, robot=obs))
            for n, g in obs.blocks.items():
                assert not out[n].stale, (k, n)
                assert np.linalg.norm(out[n].pose.p - g.p) < 0.003, (k, n)
                assert box_angle_deg(out[n].pose, g) < 2.0, (k, n)
        assert calls  # later frames searched only around the predicted blocks
        tr.close()
    finally:
        scene.close()


def test_box_icp_does_not_rest_a_block_on_its_own_top_face():
    """Started one block height too high, the box's bottom face fits the real top face; with the view
    directions a point may only match a face turned to its camera, so that fit is not accepted."""
    from subta_vision.pointcloud import box_icp

    rng = np.random.default_rng(4)
    half = np.asarray(SIZE) / 2
    pts = []
    for axis, sign in ((2, 1.0), (1, 1.0), (0, -1.0)):
        q = rng.uniform(-half, half, (400, 3))
        q[:, axis] = sign * half[axis]
        pts.append(q)
    world = np.concatenate(pts) + np.array([0.0, 0.45, 0.015]) + rng.normal(0, 0.0005, (1200, 3))
    eye = np.array([-0.3, 0.9, 0.5])
    wrong = Pose((0.0, 0.45, 0.015 + SIZE[2]), (0.0, 0.0, 0.0, 1.0)).matrix()
    stages = [(0.016, 4), (0.008, 4), (0.006, 12)]
    _, fit_blind, *_ = box_icp(world, wrong, half, stages, 0.008, coarse=2)
    t, fit, *_ = box_icp(world, wrong, half, stages, 0.008, coarse=2, view=world - eye)
    assert fit_blind > 0.3  # the wrong minimum explains the top face without the view test
    assert fit < 0.6 or abs(t[2, 3] - 0.015) < 0.002


def _box_points(rng, half, pose, faces, n=300, noise=0.0007):
    pts = []
    for axis, sign in faces:
        q = rng.uniform(-half, half, (n, 3))
        q[:, axis] = sign * half[axis]
        pts.append(q)
    q = np.concatenate(pts) + rng.normal(0, noise, (n * len(faces), 3))
    return q @ pose[:3, :3].T + pose[:3, 3]


def test_box_icp_many_matches_one_block_at_a_time():
    """Blocks fitted together (one vectorised pass per iteration) end exactly where each would alone:
    one started far off (runs the coarse stages), ones near their pose (skip them, converge early),
    one with view directions, one without points."""
    from subta_vision.pointcloud import box_icp, box_icp_many

    rng = np.random.default_rng(5)
    half = np.asarray(SIZE) / 2
    stages = [(0.016, 4), (0.008, 4), (0.006, 12)]
    clouds, inits, views, truths = [], [], [], []
    eye = np.array([0.3, 0.9, 0.5])
    for k, (off, yaw) in enumerate([(0.006, 0.08), (0.0003, 0.002), (0.001, 0.01), (0.0, 0.0)]):
        truth = Pose((0.1 * k - 0.15, 0.45, 0.015), tuple(quat_from_rpy(0.0, 0.0, 0.3 * k))).matrix()
        pts = _box_points(rng, half, truth, ((2, 1.0), (0, 1.0), (1, -1.0)), n=200 + 100 * k)
        if k == 3:
            pts = pts[:0]
        init = Pose(tuple(truth[:3, 3] + [off, -off, off / 2]), tuple(quat_from_rpy(0.0, 0.0, 0.3 * k + yaw))).matrix()
        clouds.append(pts)
        inits.append(init)
        views.append(pts - eye)
        truths.append(truth)
    for with_view in (False, True):
        together = box_icp_many(clouds, inits, half, stages, 0.008, coarse=2, views=views if with_view else None)
        iters = []
        for k in range(len(clouds)):
            alone = box_icp(clouds[k], inits[k], half, stages, 0.008, coarse=2, view=views[k] if with_view else None)
            assert np.allclose(together[k][0], alone[0], atol=1e-10), k
            assert together[k][1:] == pytest.approx(alone[1:], rel=1e-9), k
            iters.append(alone[4])
            if len(clouds[k]):
                assert np.linalg.norm(alone[0][:3, 3] - truths[k][:3, 3]) < 0.002, k
        assert iters[0] > iters[1]  # the far start ran the coarse stages, the near one did not
        assert together[3][3] == 0 and together[3][2] == float("inf")


def test_pointcloud_tracking_cloud_and_owners_match_the_plain_versions():
    """The tracking fast path - the ROI rectangle searched per camera, heights tested on the pixel grid,
    owners from rows - yields the very points of the per-pixel ROI crop and the same owners as the
    dense nearest-box search."""
    pytest.importorskip("open3d")
    from subta_vision.pointcloud import box_distance

    truth = {"b0": _flat(-0.06, 0.44, 0.3), "b1": _flat(0.05, 0.47, -0.4), "b2": _flat(0.0, 0.40, 1.2),
             "b3": _flat(0.15, 0.55, 0.1)}  # not predicted: outside every search region
    scene = _Scene(truth)
    try:
        from subta_vision.params import PointCloudParams
        from subta_vision.pointcloud import PointCloudTracker

        tr = PointCloudTracker(PointCloudParams(cameras=_small_rig(), renderer="tiny", stride=2))
        tr.reset(_ctx(scene))
        world = WorldState(tick=0, t_s=0.0, robot=scene.observe())
        frames = tr.source.capture(0.0)
        # Predictions a few mm off the truth, one of them partly outside the images' search.
        poses = [truth[n].matrix() for n in ("b0", "b1", "b2")]
        poses[1][:3, 3] += [0.004, -0.003, 0.0]
        fast, cam = tr._track_cloud(frames, poses)
        plain, eye = tr._cloud(frames, world, around=poses)
        assert len(fast) > 1000 and len(fast) == len(plain)
        order_f, order_p = np.lexsort(fast.T), np.lexsort(plain.T)
        assert np.allclose(fast[order_f], plain[order_p], atol=1e-12)
        assert np.allclose(tr._origins[cam][order_f], eye[order_p])
        # A predicted box reaching behind a camera (here: around the top camera): that image is searched
        # whole (b3 too), the others around the boxes, as the per-pixel crop does.
        behind = np.eye(4)
        behind[:3, 3] = tr.cams[2].T_wc[:3, 3]
        fast2, _cam2 = tr._track_cloud(frames, poses + [behind])
        plain2, _eye2 = tr._cloud(frames, world, around=poses + [behind])
        assert len(fast2) > len(fast) and len(fast2) == len(plain2)
        assert np.allclose(fast2[np.lexsort(fast2.T)], plain2[np.lexsort(plain2.T)], atol=1e-12)
        # Plus points scattered around the blocks: some owned by none, some near two.
        pts = np.concatenate([fast, np.random.default_rng(6).uniform([-0.2, 0.3, 0.0], [0.2, 0.6, 0.1], (3000, 3))])
        dist = np.stack([box_distance((pts - t[:3, 3]) @ t[:3, :3], tr.half) for t in poses], axis=1)
        ref = np.where(dist.min(axis=1) < tr.params.crop_margin_m, dist.argmin(axis=1), -1)
        owner = tr._owners(pts, poses)
        assert np.array_equal(owner, ref) and set(owner) == {-1, 0, 1, 2}
        tr.close()
    finally:
        scene.close()


def test_pointcloud_tracking_removes_the_owned_points_in_the_gripper_boxes():
    """A hand closing on b0 (fingers over its top and sides): the points it covers are not tracked, the
    far hand (whose boxes are skipped) removes nothing."""
    pytest.importorskip("open3d")
    from subta_vision.base import gripper_boxes, points_in_boxes

    truth = {"b0": _flat(-0.06, 0.44, 0.0), "b1": _flat(0.07, 0.47, 0.5)}
    scene = _Scene(truth)
    try:
        from subta_vision.params import PointCloudParams
        from subta_vision.pointcloud import PointCloudTracker

        down = (1.0, 0.0, 0.0, 0.0)  # EE z (toward the fingertips) pointing down
        hands = {"left": Pose((-0.06, 0.44, SIZE[2]), down), "right": Pose((0.4, 0.8, 0.4), down)}
        robot = scene.observe()
        robot.ee, robot.gripper_width_m = hands, {"left": 0.02, "right": 0.08}
        robot.grasped = {"left": None, "right": None}
        clouds = {}
        for mask in (True, False):
            tr = PointCloudTracker(PointCloudParams(cameras=_small_rig(), renderer="tiny", stride=2, robot_mask=mask))
            tr.reset(_ctx(scene))
            tr.update(WorldState(tick=0, t_s=0.0, robot=scene.observe()))
            out = tr.update(WorldState(tick=1, t_s=0.05, robot=robot))
            assert not out["b1"].stale
            clouds[mask] = (tr.last_cloud, tr.last_owner)
            tr.close()
        boxes = gripper_boxes(robot)
        pts, own = clouds[False]
        covered = int(points_in_boxes(pts[own >= 0], boxes).sum())
        assert covered > 50
        pts_m, own_m = clouds[True]
        assert not points_in_boxes(pts_m[own_m >= 0], boxes).any()
        assert len(pts_m) == len(pts) - covered
    finally:
        scene.close()


def test_box_icp_looser_tolerance_stops_sooner_near_the_same_pose():
    """A looser convergence test (0.1 mm, 1 mrad, via the tracker's icp_tol_m / icp_tol_rad, whose defaults are
    box_icp's tight test) ends the fits sooner, within a fraction of the tracking error of the same pose."""
    from subta_vision.params import PointCloudParams
    from subta_vision.pointcloud import box_icp

    p = PointCloudParams()
    rng = np.random.default_rng(7)
    half = np.asarray(SIZE) / 2
    stages = [(0.016, 4), (0.008, 4), (0.006, 12)]
    saved = 0
    for k in range(6):
        truth = Pose((0.05 * k, 0.45, 0.015), tuple(quat_from_rpy(0.0, 0.0, 0.5 * k))).matrix()
        pts = _box_points(rng, half, truth, ((2, 1.0), (0, 1.0), (1, 1.0)), n=500, noise=0.001)
        init = Pose(tuple(truth[:3, 3] + [0.0006, -0.0004, 0.0002]), tuple(quat_from_rpy(0.004, 0.0, 0.5 * k + 0.01))).matrix()
        view = pts - np.array([0.6, 1.0, 0.5])
        tight = box_icp(pts, init, half, stages, 0.008, coarse=2, view=view)
        loose = box_icp(pts, init, half, stages, 0.008, coarse=2, tol_m=1e-4, tol_rad=1e-3, view=view)
        default = box_icp(pts, init, half, stages, 0.008, coarse=2, tol_m=p.icp_tol_m, tol_rad=p.icp_tol_rad,
                          view=view)
        assert np.array_equal(default[0], tight[0])  # the tracker's defaults: box_icp's tight test
        assert loose[4] <= tight[4]
        saved += tight[4] - loose[4]
        assert np.linalg.norm(loose[0][:3, 3] - tight[0][:3, 3]) < 0.0002
        a = Pose.from_matrix(loose[0][:3, :3], loose[0][:3, 3])
        assert box_angle_deg(a, Pose.from_matrix(tight[0][:3, :3], tight[0][:3, 3])) < 0.1
    assert saved >= 3  # iterations saved over the six fits
