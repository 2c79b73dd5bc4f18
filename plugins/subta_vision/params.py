"""Config models of the vision trackers (pydantic only: importing this stays light)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from subta_vision.cameras import CameraModel, DepthNoise
from subta_vision.markers import MarkerLayout

__all__ = ["VisionCommon", "ArucoParams", "PointCloudParams"]


class VisionCommon(BaseModel):
    model_config = ConfigDict(extra="forbid")
    cameras: list[CameraModel] | None = Field(
        None, description="Cameras (intrinsics, extrinsics, rate); default: three cameras around the table.")
    calibration: str | None = Field(None, description="YAML/JSON calibration file with the cameras "
                                                      "(overrides 'cameras'); see docs/vision.md.")
    width: int = Field(848, ge=64, description="Image width of the default cameras.")
    height: int = Field(480, ge=48, description="Image height of the default cameras.")
    fov_deg: float = Field(62.0, gt=10, lt=150, description="Horizontal field of view of the default cameras.")
    camera_rate_hz: float = Field(30.0, gt=0, description="Frame rate of the default cameras.")
    renderer: Literal["auto", "egl", "tiny"] = Field(
        "auto", description="Simulated cameras: pybullet's EGL plugin (headless OpenGL), TinyRenderer, or "
                            "auto = EGL where it loads, else TinyRenderer.")
    depth_noise: DepthNoise = Field(default_factory=DepthNoise, description="Simulated depth noise (D435-like).")
    markers: MarkerLayout = Field(default_factory=MarkerLayout, description="ArUco markers on the block faces.")
    stale_decay: float = Field(0.9, ge=0, le=1, description="Confidence factor per update a block is not seen.")
    robot_mask: bool = Field(True, description="Ignore image/depth data inside the gripper boxes "
                                               "(from the robot's EE poses and gripper widths).")


class ArucoParams(VisionCommon):
    corner_refinement: Literal["edges", "subpix", "contour", "apriltag", "none"] = Field(
        "edges", description="Marker corners: 'edges' = cv2.aruco sub-pixel refinement, then the corners "
                             "re-estimated as intersections of lines fitted to the four outer marker edges "
                             "(sub-pixel intensity profiles all along each edge); else a cv2.aruco method only.")
    edge_passes: int = Field(2, ge=1, le=5, description="Passes of the edge-line corner refinement.")
    flip_ratio: float = Field(2.0, ge=1, description="An IPPE solution is unambiguous when the other solution's "
                                                     "reprojection error is this many times larger.")
    max_reproj_px: float = Field(2.5, gt=0, description="Markers whose best IPPE reprojection error exceeds this "
                                                        "(px RMS) are dropped.")
    min_marker_px: float = Field(10.0, ge=0, description="Markers smaller than this (side, px) are dropped.")
    outlier_deg: float = Field(20.0, gt=0, description="Marker poses further than this from the block's "
                                                       "consensus orientation are dropped.")
    outlier_m: float = Field(0.02, gt=0, description="Marker poses further than this from the consensus "
                                                     "position are dropped.")
    roi_detection: bool = Field(True, description="Between full-image detections, search markers only in image "
                                                  "rectangles around the predicted blocks.")
    roi_margin_px: int = Field(24, ge=0, description="Margin of those rectangles around a block's projected box.")
    roi_threshold_windows: tuple[int, int] = Field(
        (5, 15), description="Adaptive-threshold window sizes (min, max; step 10) of the detector in those "
                             "rectangles (two thresholdings; whole-image detection uses OpenCV's three, 3-23).")
    full_every: int = Field(10, ge=1, description="Detect in the whole images every this many updates.")
    reacquire_every: int = Field(3, ge=1, description="While a block is stale or never seen, detect in the whole "
                                                      "images every this many updates.")
    track_gate_m: float = Field(0.02, gt=0, description="A block refined from its prediction (tracking) must stay "
                                                        "this near it, else it is re-estimated from its markers.")
    track_gate_deg: float = Field(10.0, gt=0, description="Same, for the orientation change.")
    refine_iterations: int = Field(5, ge=0, description="Gauss-Newton steps of the joint multi-camera, "
                                                        "multi-marker reprojection refinement (0 = off).")


class PointCloudParams(VisionCommon):
    stride: int = Field(3, ge=1, le=16, description="Use every stride-th depth pixel in each direction.")
    voxel_m: float = Field(0.003, ge=0, description="Voxel size of the full fused cloud used to (re-)acquire "
                                                    "blocks (0 = no downsampling); tracking uses the cropped "
                                                    "cloud as back-projected.")
    roi_margin_m: float = Field(0.02, gt=0, description="Tracking back-projects only the image regions of the "
                                                        "predicted blocks grown by this much.")
    max_points_per_block: int = Field(1500, ge=10, description="A block's owned points are evenly thinned to at "
                                                              "most this many before ICP.")
    icp: Literal["box", "open3d"] = Field(
        "box", description="Tracking ICP: 'box' = point-to-plane Gauss-Newton against the exact box faces "
                           "(numpy; a block that has not moved skips the coarse passes); 'open3d' = Open3D "
                           "point-to-plane ICP against a sampled box model (slower). Acquisition always uses Open3D.")
    table_plane: Literal["known", "ransac"] = Field(
        "known", description="Table removal: the known plane z = 0, or a RANSAC plane fitted at reset.")
    table_clearance_m: float = Field(0.004, ge=0, description="Points less than this above the table are removed.")
    crop_margin_m: float = Field(0.015, gt=0, description="A point belongs to the nearest predicted block when "
                                                          "within this distance of its surface.")
    max_corr_m: float = Field(0.008, gt=0, description="ICP correspondence distance.")
    icp_iterations: int = Field(12, ge=1, description="Point-to-plane ICP iterations per block per frame at the "
                                                      "final cut-off (at most: 'box' stops once converged).")
    icp_tol_m: float = Field(5e-5, gt=0, description="'box' ICP: a stage ends once a step moves the block less "
                                                      "than this (and turns it less than icp_tol_rad). Looser is "
                                                      "faster (1e-4 m, 1e-3 rad: ~2 iterations fewer a frame) but "
                                                      "lost a block in a few more session ticks.")
    icp_tol_rad: float = Field(2e-4, gt=0, description="'box' ICP: the rotation part of that convergence test.")
    model_spacing_m: float = Field(0.003, gt=0, description="Spacing of the sampled block model surface.")
    min_points: int = Field(25, ge=3, description="Fewer owned points than this: the block is not seen (stale).")
    max_rmse_m: float = Field(0.004, gt=0, description="ICP inlier RMSE above this: the fit is rejected.")
    max_jump_m: float = Field(0.04, gt=0, description="ICP corrections larger than this are rejected.")
    reacquire_every: int = Field(4, ge=1, description="Try to re-acquire stale blocks every this many updates.")
    reacquire_radius_m: float = Field(0.30, gt=0, description="A stale block is re-acquired only this near its "
                                                               "last pose (5 cm for the first acquisition).")
    dbscan_eps_m: float = Field(0.008, gt=0, description="DBSCAN radius for segmenting unexplained points.")
    dbscan_min_points: int = Field(8, ge=1, description="DBSCAN core point count.")
