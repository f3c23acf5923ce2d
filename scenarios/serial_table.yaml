# The default scan with a real table on a serial line (!SerialTable): the simulator
# runs paced to the wall clock, the table is driven with the ASCII protocol
# (docs/protocol.md) and the plant's table follows the measured angle.
#
# Against the emulator instead of a table:
#     scancell table-emulator --trigger-hz 25        # prints a pty path, e.g. /dev/pts/3
#     (then set url below to that path, or pass socket://127.0.0.1:PORT with --tcp PORT)
#     scancell simulate --scenario scenarios/serial_table.yaml
# The table powers up at 0 deg: the scan first turns it to the start angle.
# A missing device stops the build with an error naming the url, before any motion.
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
table: !SerialTable
  url: /dev/ttyUSB0
  timeout_s: 0.5
  # H readings per second (the speed is estimated from them; docs/drivers.md).
  poll_hz: 50
trigger_hz: 25
