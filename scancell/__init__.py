"""scancell: a robot + rotary-table 3D laser scanning cell.

Rooms (each importable on its own):

- ``scancell.models``    the cell's geometry numbers, URDF/SDF models, the plant loader
- ``scancell.planning``  kinematics, scan paths, value function, maps, table planners
- ``scancell.hardware``  table firmware core, ASCII protocol, device emulator, serial client
- ``scancell.diagrams``  Drake systems, scenarios and the diagram builder

Inside, everything is SI with angles in radians; degrees and millimetres appear only
at the edges (files, the serial protocol, the command line) through ``scancell.units``.
"""

__version__ = "0.1.0"
