"""Built-in plugin: simulated robot backends (pybullet).

Importing this package does not import pybullet; the robot module only imports it in
``PybulletRobot.connect``.
"""

from subta.plugins import hookimpl


@hookimpl
def subta_register_components(register):
    from subta_sim.params import PybulletParams
    from subta_sim.robot import PybulletRobot

    register("robot", "pybullet", PybulletRobot, params=PybulletParams,
             description="Two Franka Pandas on a table in headless pybullet, with the task's blocks "
             "(EE frame: panda_grasptarget, z = approach, y = finger direction).")
