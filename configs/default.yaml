# The default session: `subta run` with no arguments. M3 (full SUBTA) on horse, with the
# digital twin recorded to twin.rrd in the output folder (open it with `rerun twin.rrd`).
extends: m3.yaml
task: horse
observers:
  - type: rerun
