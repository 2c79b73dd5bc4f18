# M1, standard teleoperation: direct retargeting, no motion support, no task knowledge.
mode: m1
seed: 0
rate_hz: 20          # control and recording rate (physics runs at 240 Hz inside the robot)
timeout_s: 180       # simulated seconds before the session ends unsuccessfully
output: runs/{task}-{mode}-seed{seed}
robot:
  type: pybullet
operator:
  type: synthetic
tracker:
  type: groundtruth
  pos_noise_m: 0.001
  latency_ticks: 1
metrics:
  pos_tol_m: 0.04    # "correctly placed": within 4 cm ...
  ori_tol_deg: 15    # ... and 15 degrees of the anchor-relative target
