"""Configuration of the pybullet robot backend (pydantic only, no pybullet import)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

__all__ = ["PybulletParams", "PANDA_HOME"]

# Panda home posture: elbow up, hand pointing down, fingers across the robot's x axis.
PANDA_HOME = (0.0, -0.6, 0.0, -2.4, 0.0, 1.8, 0.785)

Vec3 = tuple[float, float, float]


class PybulletParams(BaseModel):
    """Parameters of the simulated two-Panda cell."""

    model_config = ConfigDict(extra="forbid")

    # --- physics -----------------------------------------------------------------------
    physics_hz: float = Field(
        240.0, gt=0, description="Physics rate; each step(dt) runs round(dt * physics_hz) sub-steps.")
    gravity_m_s2: float = Field(-9.81, description="Gravity along world z.")
    solver_iterations: int = Field(
        20, ge=1, le=500, description="Bullet constraint-solver iterations per sub-step (speed vs. contact stiffness).")
    block_sleeping: bool = Field(
        True, description="Let Bullet put a block to sleep once it (and all it touches) has been nearly still "
        "for 2 s; anything moving that touches it wakes it. A resting block then costs no solver time.")
    rigid_blocks: bool = Field(
        False, description="The blocks, the table and the floor are Bullet rigid bodies (pybullet's "
        "useMaximalCoordinates) instead of multibodies without links. Their contacts with each other then take "
        "Bullet's plain rigid-body solver rows, which cost less than multibody rows (session 27: M1 about 14 % "
        "faster, but M3 succeeded less often on pyramid and horse; docs/robot.md). Off: the physics of session "
        "26 and its sessions.")
    split_impulse: bool = Field(
        True, description="Bullet's split impulse for contacts between rigid bodies (pybullet's useSplitImpulse, "
        "its default): penetration is corrected by a separate position step instead of by extra velocity. "
        "Multibody contacts never use it, so it matters only with rigid_blocks.")
    friction_anchor: bool = Field(
        True, description="Bullet's friction anchor on every block (pybullet's changeDynamics frictionAnchor): a "
        "contact that persists keeps the point where it began, so static friction holds a resting block where it "
        "is instead of letting it creep. Off (session 30's physics): a horse built at its goal poses turns by "
        "about 1 deg in 6 s with nothing touching it (docs/robot.md, Friction anchor).")
    cone_friction: bool = Field(
        False, description="Bullet's friction cone for contacts (pybullet's enableConeFriction, its default); "
        "False: two friction directions per contact point instead, which costs less solver time and gives "
        "other sessions.")

    # --- cell layout ---------------------------------------------------------------------
    left_base_m: Vec3 = Field((-0.40, 0.0, 0.0), description="World position of the left Panda's base.")
    right_base_m: Vec3 = Field((0.40, 0.0, 0.0), description="World position of the right Panda's base.")
    base_yaw_deg: float = Field(
        90.0, description="Yaw of both bases; 90 makes the arms face +y, away from the operator.")
    table_min_m: tuple[float, float] = Field((-0.80, -0.30), description="Table top x, y lower corner (top at z = 0).")
    table_max_m: tuple[float, float] = Field((0.80, 0.90), description="Table top x, y upper corner.")
    table_thickness_m: float = Field(0.05, gt=0, description="Thickness of the table box under z = 0.")
    table_height_m: float = Field(0.75, gt=0, description="Height of the table top above the floor (a block "
                                  "pushed off the table lands there and counts as lost).")
    table_friction: float = Field(0.6, ge=0, description="Lateral friction of the table top.")
    table_contact_stiffness: float | None = Field(
        None, gt=0, description="(session 27 pilot) Contact stiffness of the table top, N/m (pybullet's "
        "changeDynamics contactStiffness): contacts with the table become a stiff spring-damper instead of "
        "Bullet's rigid contact, so a finger pressing a block down sinks it less. None: Bullet's rigid contact.")
    table_contact_damping: float = Field(
        600.0, gt=0, description="... its damping, N s/m (used only with table_contact_stiffness).")
    home_joints: tuple[float, float, float, float, float, float, float] = Field(
        PANDA_HOME, description="Initial arm joints (rad) and the null-space rest posture of the IK.")

    # --- block placement -----------------------------------------------------------------
    block_x_range_m: tuple[float, float] = Field(
        (-0.40, 0.40), description="x range of block centres at start (the pick-up band).")
    block_y_range_m: tuple[float, float] = Field(
        (0.28, 0.45), description="y range of block centres at start (the pick-up band, nearer the robots).")
    block_clearance_m: float = Field(
        0.04, ge=0, description="Minimum free gap between the footprints of two blocks at start.")
    block_min_center_distance_m: float = Field(
        0.12, ge=0, description="Minimum distance between two block centres at start.")
    assembly_center_m: tuple[float, float] = Field(
        (0.0, 0.58), description="Centre of the assembly area kept free of blocks at start.")
    assembly_radius_m: float = Field(
        0.12, ge=0, description="Radius of the assembly area; no block footprint may enter it at start.")
    placement_attempts: int = Field(
        2000, ge=1, description="Rejection-sampling attempts per block before the placement is restarted.")

    # --- safety ---------------------------------------------------------------------------
    workspace_min_m: Vec3 = Field(
        (-0.70, 0.05, 0.01), description="Lower corner of the box the end-effector target is clamped into.")
    workspace_max_m: Vec3 = Field(
        (0.70, 0.90, 0.70), description="Upper corner of the box the end-effector target is clamped into.")
    max_ee_speed_m_s: float = Field(
        0.5, gt=0, description="End-effector linear speed limit (applied to the target each control period).")
    max_ee_angular_speed_deg_s: float = Field(
        360.0, gt=0, description="End-effector angular speed limit of the target orientation.")
    max_joint_speed_rad_s: float = Field(
        2.0, gt=0, description="Arm joint speed limit (per-period change of joint targets and motor max velocity).")
    joint_limit_margin_rad: float = Field(
        0.02, ge=0, description="Joint targets are kept this far inside the URDF joint limits.")
    arm_min_distance_m: float = Field(
        0.03, ge=0, description="The two arms are kept at least this far apart (checked on the commanded joints); "
        "a joint move that would bring them closer is shortened, or held when they are already too close.")
    table_clearance_m: float = Field(
        0.01, ge=0, description="Arm links 2 to the hand are kept at least this far above the table top "
        "(checked on the commanded joints).")
    arm_block_clearance_m: float = Field(
        0.0, ge=0, description="Arm links 3 to the hand (upper arm, forearm, wrist and hand; not the fingers) are "
        "kept at least this far from every block the arm does not hold, by the same guard (checked on the commanded "
        "joints against the blocks where they are now); 0: off, the arms may knock blocks over.")
    arm_force_n: float = Field(
        240.0, gt=0, description="Maximum motor force/torque of the arm joints (clipped to the URDF effort).")

    # --- IK -------------------------------------------------------------------------------
    ik_redundancy_pull: float = Field(
        0.0, ge=0, le=1, description="Share of the way the IK seed's redundant elbow rotation (joint 3) is pulled "
        "back to the rest posture each control period (0: plain warm start).")
    elbow_out_rad: float = Field(
        0.0, description="Rest posture of joint 3 turned by this much, mirrored per arm (+: elbows outward).")
    ik_solver: Literal["dls", "native", "pybullet"] = Field(
        "native", description="dls: joint-limited damped least squares from the last joint command with a null-space "
        "pull toward the rest posture (see ik_nullspace_gain, ik_azimuth_rest), on pybullet's forward kinematics "
        "and Jacobians of a kinematics twin; native: the same steps on the Panda's own forward kinematics (the "
        "kinematic backend's, in C where built; about 10x cheaper, and the sessions differ from dls's in the "
        "last bits, then more: docs/robot.md); pybullet: pybullet's calculateInverseKinematics with null-space "
        "arrays, clipped, with a DLS fallback.")
    ik_nullspace_gain: float = Field(
        0.3, ge=0, le=1, description="dls: share of the way toward the rest posture taken in the null space per "
        "iteration (keeps the redundant elbow rotation from drifting).")
    ik_nullspace_joints: tuple[int, ...] = Field(
        (1, 3), description="dls: joints (1-7, as in the Panda's panda_joint1..7) pulled toward the rest posture in "
        "the null space; the others only follow the task. Joint 1 toward the target's azimuth and joint 3 back to 0 "
        "keep the elbow in the vertical plane through base and hand (docs/robot.md).")
    ik_azimuth_rest: bool = Field(
        True, description="dls: turn the rest posture's base joint toward the target, so the elbow stays in the "
        "vertical plane through base and target instead of swinging toward the other arm (used when joint 1 is "
        "in ik_nullspace_joints).")
    ik_restart_residual_m: float = Field(
        0.01, ge=0, description="dls: when the warm-started solution misses the target by more than this (m, plus "
        "0.1 m per rad of orientation), a solve from the rest posture is tried and the arm moves over to it if it "
        "gets within half the miss (0: never).")
    ik_blocked_restart_ticks: int = Field(
        3, ge=0, description="dls: after this many control periods, of the last twice as many, in which the "
        "clearance guard shortened an arm's move (its elbow against the table or the other arm), the restarts' "
        "solves are tried, and the arm moves over to one if it reaches the target (within ik_restart_residual_m) and "
        "is clear (0: never). At most once per second per arm.")
    ee_equivalents: bool = Field(
        True, description="dls: where a command offers equivalent EE targets (a snap holding a symmetric block, "
        "RobotCommand.ee_equivalents), the arm drives to the first one the joint-limited IK reaches from where it "
        "is; off: always to the commanded one.")
    ik_restart_unwinds_held: bool = Field(
        True, description="dls: a restart may move the arm over to a branch with joint 7 (the wrist's roll) turned "
        "more than half a turn from where it is while the gripper is closed. Off (session 16, opt-in): not while "
        "closed, nor while the open fingers are still around the block just let go (flip_release_clearance_m); "
        "the arm stays at the joint limit as a real arm's controller would, instead of unwinding the wrist "
        "nearly a full turn with a block in hand (which swings the block through whatever is near).")
    ik_restart_wrist_turn: bool = Field(
        True, description="dls: the restarts also solve from the rest posture with joint 7 turned half a turn (the "
        "wrist the other way round); the residual restart takes the closer of the two, a posture clear of the table "
        "and the other arm first, the blocked restart the first that is clear; off: from the rest posture only "
        "(session 10 and before).")
    ik_stall_ratio: float = Field(
        0.97, gt=0, description="dls: after 3 iterations, stop once an iteration leaves the miss above this share of "
        "the previous one (no more progress: a joint at its limit, a target out of reach); 1.0 stops only when the "
        "miss grows, a large value never.")
    flip_release_clearance_m: float = Field(
        0.03, ge=0, description="After the gripper opens on a block, the wrist does not turn half a turn about the "
        "approach axis (to the twin orientation the joint limits prefer) while a finger or the hand is this close to "
        "that block: turning, the arm would swing the open fingers through it and knock it over (0: it may turn at "
        "once), m.")
    flip_release_hold_s: float = Field(
        1.0, ge=0, description="... for this long after the gripper opened at most: an arm held at a joint limit may "
        "not get its fingers clear without the turn, s.")
    ik_iterations: int = Field(20, ge=1, description="maxNumIterations of pybullet's IK per command.")
    ik_residual_m: float = Field(1e-4, gt=0, description="residualThreshold of pybullet's IK.")
    ik_fallback_residual_m: float = Field(
        0.005, gt=0, description="When pybullet's IK solution had to be clipped at a joint limit and misses the "
        "target by more than this (m, plus 0.1 m per rad), a joint-limited damped-least-squares solve from the "
        "current joints is used instead if it gets closer.")

    # --- gripper ----------------------------------------------------------------------------
    gripper_force_n: float = Field(40.0, gt=0, description="Finger force when closing (per finger).")
    gripper_open_width_m: float = Field(
        0.08, gt=0, le=0.08, description="Finger opening when the gripper is commanded open (sum of both fingers).")
    gripper_speed_m_s: float = Field(0.1, gt=0, description="Maximum finger joint speed.")
    finger_friction: float = Field(1.0, ge=0, description="Lateral friction of the finger pads.")
    attach_on_grasp: bool = Field(
        True, description="While closing with both fingers on the same block, hold it with a force-limited fixed "
        "constraint (removed as soon as the gripper opens or the contacts are lost).")
    attach_max_force_n: float = Field(60.0, gt=0, description="Force limit of the grasp constraint.")

    # --- camera -----------------------------------------------------------------------------
    camera_eye_m: Vec3 = Field((0.0, -0.55, 1.35), description="Render camera position (behind/above the operator).")
    camera_target_m: Vec3 = Field((0.0, 0.42, 0.0), description="Point the render camera looks at.")
    camera_fov_deg: float = Field(50.0, gt=0, lt=180, description="Vertical field of view of the render camera.")
    draw_arms: bool = Field(
        False, description="Load the arms' visual meshes even when the session records no video, for render() "
        "called from your own code; without them pybullet draws the coarser collision meshes. With --video they "
        "are always loaded; nothing else draws them, and they take most of the arms' load time.")

    @model_validator(mode="after")
    def _check(self) -> PybulletParams:
        for lo, hi, name in (
            (self.workspace_min_m, self.workspace_max_m, "workspace"),
            (self.table_min_m, self.table_max_m, "table"),
        ):
            if any(a >= b for a, b in zip(lo, hi, strict=True)):
                raise ValueError(f"{name} lower corner must be below its upper corner on every axis")
        for rng, name in ((self.block_x_range_m, "block_x_range_m"), (self.block_y_range_m, "block_y_range_m")):
            if rng[0] > rng[1]:
                raise ValueError(f"{name}: the lower bound is above the upper bound")
        return self
