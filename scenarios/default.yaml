# The default scan: the cylinder workpiece, a helix around its side, the table run
# by its firmware on the simulated table joint.  `scancell simulate --scenario
# scenarios/default.yaml` (this is what `make demo` runs).
workpiece: cylinder
pattern: cylinder
dt_s: 0.2
standoff_mm: 150
flags: RIGHTY ABOVE NOFLIP
map_angles: 360
planner:
  omega_max_deg_s: 30
  accel_max_deg_s2: 60
  lookahead: 45
  n_rays: 21
table: !SimTable
  loop_hz: 1000
trigger_hz: 25
