"""Builds the optional C extensions: the GED kernel's (subta/scene/_gedfast.c) and the Panda
kinematics of the robot backends (plugins/subta_sim/_pandakin.c); the rest of the package is
configured in pyproject.toml. Where no C compiler is found the build goes on without them, and
both run their pure-Python paths (the GED kernel with the same results; the kinematics:
docs/robot.md)."""

from setuptools import Extension, setup

setup(ext_modules=[
    Extension("subta.scene._gedfast", ["subta/scene/_gedfast.c"], optional=True, extra_compile_args=["-O2"]),
    # -ffp-contract=off: no fused multiply-adds, so its forward kinematics is the Python path's to the bit
    Extension("subta_sim._pandakin", ["plugins/subta_sim/_pandakin.c"], optional=True,
              extra_compile_args=["-O2", "-ffp-contract=off"]),
])
