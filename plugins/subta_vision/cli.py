"""``subta cameras calibrate``: intrinsics (and the board's pose = extrinsics) from ChArUco images.

Wire with ``add_parsers(subparsers)`` from ``subta/cli/main.py``. cv2 is imported only when
the command runs.
"""

from __future__ import annotations

import glob
from pathlib import Path

import numpy as np

from subta.errors import UserError

__all__ = ["add_parsers", "cmd_calibrate", "calibrate_charuco"]


def add_parsers(subparsers) -> None:
    c = subparsers.add_parser("cameras", help="camera calibration for the vision trackers")
    cs = c.add_subparsers(dest="cameras_command", required=True)
    s = cs.add_parser(
        "calibrate",
        help="calibrate one camera from ChArUco board views (image files or a live VideoCapture index)",
        description="Detects a ChArUco board in each view, runs cv2.calibrateCameraCharuco and writes the "
                    "camera (fx fy cx cy, distortion) to a YAML/JSON calibration file the trackers read "
                    "(tracker param 'calibration'). With --board-pose, the last view's board pose gives "
                    "the extrinsics: the board's frame is taken as the world frame (lay it on the table "
                    "with its origin at the world origin).")
    s.add_argument("images", nargs="*", help="image files or glob patterns (quote them)")
    s.add_argument("--device", type=int, default=None, help="VideoCapture index to grab frames from instead")
    s.add_argument("--frames", type=int, default=20, help="frames to grab from --device (default 20)")
    s.add_argument("--name", default="cam", help="camera name in the calibration file")
    s.add_argument("--squares", type=int, nargs=2, default=(7, 5), metavar=("X", "Y"),
                   help="board squares in x and y (default 7 5)")
    s.add_argument("--square-m", type=float, default=0.03, help="square side in metres (default 0.03)")
    s.add_argument("--marker-m", type=float, default=0.022, help="marker side in metres (default 0.022)")
    s.add_argument("--dictionary", default="DICT_4X4_50", help="ArUco dictionary (default DICT_4X4_50)")
    s.add_argument("--rate-hz", type=float, default=30.0, help="frame rate written to the file")
    s.add_argument("--board-pose", action="store_true", help="write the extrinsics from the last view")
    s.add_argument("-o", "--output", required=True, metavar="FILE.yaml|FILE.json")
    s.set_defaults(fn=cmd_calibrate)


def _views(args) -> list[np.ndarray]:
    import cv2

    if args.device is not None:
        cap = cv2.VideoCapture(args.device)
        if not cap.isOpened():
            raise UserError(f"cannot open VideoCapture device {args.device}", field="--device")
        out = []
        for _ in range(args.frames):
            ok, img = cap.read()
            if ok:
                out.append(img)
        cap.release()
        return out
    files = []
    for pat in args.images:
        hits = sorted(glob.glob(pat))
        files += hits if hits else [pat]
    if not files:
        raise UserError("give image files or --device", field="images")
    out = []
    for f in files:
        img = cv2.imread(f)
        if img is None:
            raise UserError("cannot read image", file=f)
        out.append(img)
    return out


def calibrate_charuco(images: list[np.ndarray], squares=(7, 5), square_m=0.03, marker_m=0.022,
                      dictionary="DICT_4X4_50") -> dict:
    import cv2

    if marker_m >= square_m:
        raise UserError("marker side must be smaller than the square side", field="--marker-m")
    dic = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary))
    board = cv2.aruco.CharucoBoard(tuple(squares), square_m, marker_m, dic)
    det = cv2.aruco.CharucoDetector(board)
    obj_all, img_all, size = [], [], None
    for img in images:
        gray = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY) if img.ndim == 3 else img
        size = gray.shape[::-1]
        ch_corners, ch_ids, _, _ = det.detectBoard(gray)
        if ch_ids is None or len(ch_ids) < 6:
            continue
        obj, imgp = board.matchImagePoints(ch_corners, ch_ids)
        obj_all.append(obj)
        img_all.append(imgp)
    if len(obj_all) < 3:
        raise UserError(f"the board was found in {len(obj_all)} of {len(images)} views; need at least 3",
                        hint="check --squares/--square-m/--marker-m/--dictionary against the printed board")
    rms, k, dist, rvecs, tvecs = cv2.calibrateCamera(obj_all, img_all, size, None, None)
    r = cv2.Rodrigues(rvecs[-1])[0]
    t_cb = np.eye(4)
    t_cb[:3, :3], t_cb[:3, 3] = r, np.ravel(tvecs[-1])
    return {"rms_px": float(rms), "K": k, "dist": np.ravel(dist), "size": size, "world_from_camera":
            np.linalg.inv(t_cb), "views": len(obj_all)}


def cmd_calibrate(args) -> int:
    from subta_vision.cameras import CameraModel, save_calibration

    res = calibrate_charuco(_views(args), args.squares, args.square_m, args.marker_m, args.dictionary)
    k = res["K"]
    extr = res["world_from_camera"] if args.board_pose else np.eye(4)
    cam = CameraModel(name=args.name, width=int(res["size"][0]), height=int(res["size"][1]), fx=float(k[0, 0]),
                      fy=float(k[1, 1]), cx=float(k[0, 2]), cy=float(k[1, 2]),
                      distortion=[float(v) for v in res["dist"]], world_from_camera=extr.tolist(),
                      rate_hz=args.rate_hz)
    save_calibration(Path(args.output), [cam])
    print(f"{args.name}: {res['views']} views, reprojection RMS {res['rms_px']:.3f} px -> {args.output}")
    if not args.board_pose:
        print("extrinsics: identity written; rerun with --board-pose on a view of the board on the table")
    return 0
