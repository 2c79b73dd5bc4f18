# The default session: `subta run` with no arguments.
# Until the support modes land this is M1 (standard teleoperation) on horse.
extends: m1.yaml
task: horse
