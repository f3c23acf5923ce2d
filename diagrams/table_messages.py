"""Messages between the planner and any table driver (transport-free).

A ``TableCommandBatch`` is what the planner sends at one step: protocol commands
(``scancell.hardware.protocol.Command``, SI values) in order, with a sequence number
so a driver acts on each batch once.  The sim firmware executes them directly, the
serial driver writes them with ``RotaryTableClient``, the LCM driver encodes them
(``scancell.diagrams.lcm_table``).
"""

from __future__ import annotations

from dataclasses import dataclass

from scancell.hardware import protocol as pr


@dataclass(frozen=True)
class TableCommandBatch:
    seq: int = 0  # 0: nothing sent yet; each new batch has seq + 1
    commands: tuple = ()  # of pr.Command

    def __post_init__(self):
        for c in self.commands:
            if not isinstance(c, pr.Command):
                raise ValueError(f"a table command batch holds protocol Commands, got {c!r}")
