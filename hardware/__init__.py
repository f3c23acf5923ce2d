"""scancell.hardware: the rotary table's firmware, physics, protocol, emulator, client.

Plain Python + numpy + pyserial (no Drake).  Entry points:

- ``table_params.TableParams``: every number of the table (motor, gears, firmware)
- ``firmware.TableController`` / ``ControllerState``: the control law, one tick at a time
- ``firmware.TableSim``: controller + ``plant.TablePlant`` physics in lockstep
- ``protocol``: the ASCII messages and their bytes (version 2: replies name their
  command and echo the host's tag; docs/protocol.md)
- ``emulator.TableEmulator``: the device in real time on a pty or TCP port
- ``table_client.RotaryTableClient``: the host side over any pyserial URL;
  ``open_table`` (a client checked with one H)
- ``readings``: speed and motion from H readings (serial driver, LCM bridge)
- ``conformance.DocModel``: the replies docs/protocol.md prescribes, for checking devices
- ``flaky.FlakyLink``: a fault-injecting proxy on a pty (late, duplicated, dropped,
  garbled replies), for testing hosts
"""

from .firmware import ControllerState, TableController, TableSim
from .table_params import TableParams

__all__ = ["ControllerState", "TableController", "TableParams", "TableSim"]
