# The default scan with the table behind `scancell table-bridge` (!LcmTable): the
# bridge owns the serial port and speaks LCM; the diagram publishes the planner's
# command batches and reads the table status (docs/drivers.md).
#
#     scancell table-emulator --trigger-hz 25          # or a real table: /dev/ttyUSB0
#     scancell table-bridge --url /dev/pts/N           # the path the emulator printed
#     scancell simulate --scenario scenarios/lcm_table.yaml
# Without a bridge the build stops after a few seconds with an error naming the channel.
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
table: !LcmTable
  # udpm on loopback only (ttl=0); the bridge's --lcm-url must be the same.
  lcm_url: "udpm://239.255.76.67:7667?ttl=0"
  # Channels <prefix>_COMMAND and <prefix>_STATUS (the bridge's --channel-prefix).
  channel_prefix: SCANCELL_TABLE
  # The bridge's --status-hz: commands are republished at this rate too.
  status_hz: 50
trigger_hz: 25
