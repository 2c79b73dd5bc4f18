"""Built-in plugin: simulated robot backends (``pybullet``, the default; ``kinematic``, without physics).

Importing this package does not import pybullet; the robot module only imports it in
``PybulletRobot.connect``, and the kinematic backend never does.
"""

from subta.plugins import hookimpl


@hookimpl
def subta_register_components(register):
    from subta_sim.params import PybulletParams
    from subta_sim.robot import PybulletRobot

    register("robot", "pybullet", PybulletRobot, params=PybulletParams,
             description="Two Franka Pandas on a table in headless pybullet, with the task's blocks "
             "(EE frame: panda_grasptarget, z = approach, y = finger direction).")

    from subta_sim.kinematic import KinematicParams, KinematicRobot

    register("robot", "kinematic", KinematicRobot, params=KinematicParams,
             description="The same cell without physics (numpy only): kinematic arms with the same safety limits, "
             "rigid grasps, released blocks dropped level onto what is under them; no contacts, no knocks.")
