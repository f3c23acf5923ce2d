# The named scenarios of scancell.  Each states only what differs from the schema's
# defaults (scancell.diagrams.scenario.Scenario; docs/scenarios.md lists the fields).
#
#   scancell simulate --scenario-name Default
#   scancell simulate --scenario-name SerialTable --scenario-text '{table: !SerialTable {url: /dev/pts/3}}'
#   scancell simulate --scenario-file my_cell.yaml --scenario-name MyScan
#
# A one-scenario file (the fields at the top level) works with --scenario FILE.

# The default scan: the whole cylinder -- a band low on its side, a helix around the
# side, a raster over the top, joined by transfer motions and planned as one -- the
# table run by its firmware on the simulated table joint (what `make demo` and a plain
# `scancell scan` run).
Default:
  scan_plan: !WholePart
    step_mm: 6

# One helix around the cylinder's side (the schema's default scan: one path).
Helix:
  scan_plan: !SinglePath {}

# The firmware core on the simulated joint, spelled out: swap this one line for
# !SerialTable or !LcmTable to drive a real table.
SimTable:
  table: !SimTable
    loop_hz: 1000

# A real table on a serial line.  Against the emulator:
#   scancell table-emulator --trigger-hz 25      # prints a pty path, e.g. /dev/pts/3
#   scancell simulate --scenario-name SerialTable --table-url /dev/pts/3
# (--table-url is sugar for --scenario-text '{table: !SerialTable {url: ...}}').  The
# table powers up at 0 deg: the scan first turns it to the start angle; a missing
# device stops the build with an error naming the url, before any motion.
SerialTable:
  table: !SerialTable
    url: /dev/ttyUSB0
    # H readings per second (the speed is estimated from them; docs/drivers.md).
    poll_hz: 50

# The table behind `scancell table-bridge` (which owns the serial port):
#   scancell table-emulator --trigger-hz 25
#   scancell table-bridge --url /dev/pts/N
#   scancell simulate --scenario-name LcmTable
# The bus "table" is in lcm_buses (default: multicast confined to this host, see
# docs/drivers.md); without a bridge the build stops with an error naming the channel.
LcmTable:
  table: !LcmTable
    lcm_bus: table
    channel_prefix: SCANCELL_TABLE
    status_hz: 50

# A sphere scanned along a spiral from near the top down to the equator.
Sphere:
  workpiece: sphere
  pattern: sphere

# Adaptive scanning of the mold cavity: the predefined pass is the planar raster over
# the block's top; `scancell scan --scenario-name MoldAdaptive --adaptive`.
MoldAdaptive:
  workpiece: mold
  pattern: planar
