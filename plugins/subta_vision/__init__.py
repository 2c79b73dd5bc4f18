"""Built-in plugin: camera-based block trackers (ArUco markers and depth point clouds).

Importing this package imports neither cv2, open3d nor pybullet: the component modules
import them inside the functions that need them, and the registration below imports only
the pydantic parameter models.
"""

from __future__ import annotations

from subta.plugins import hookimpl


def _aruco(params):
    from subta_vision.aruco import ArucoTracker

    return ArucoTracker(params)


def _pointcloud(params):
    from subta_vision.pointcloud import PointCloudTracker

    return PointCloudTracker(params)


@hookimpl
def subta_register_components(register):
    from subta_vision.params import ArucoParams, PointCloudParams

    register("tracker", "aruco", _aruco, params=ArucoParams,
             description="ArUco markers on the block faces seen by three cameras (OpenCV), fused per block.")
    register("tracker", "pointcloud", _pointcloud, params=PointCloudParams,
             description="Fused depth point cloud of three cameras, per-block ICP tracking (Open3D).")
