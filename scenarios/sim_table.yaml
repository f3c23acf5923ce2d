# The simulated table: the firmware core (scancell.hardware.firmware) driving the
# plant's table joint at 1 kHz.  Swap the table line for !SerialTable or !LcmTable
# (see serial_table.yaml, lcm_table.yaml) to drive a real table.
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
