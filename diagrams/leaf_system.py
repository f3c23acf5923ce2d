"""The base of this package's Python Drake systems: Drake's ``LeafSystem``, with the
witness-function query of the simulator's loop made cheap.

Drake's ``Simulator`` asks the whole diagram for its witness functions again after
every step that had an unrestricted update -- in the scan diagram that is every
1 ms (the table firmware's tick).  For a system written in Python, pydrake's
trampoline of ``DoGetWitnessFunctions`` first asks pybind11 whether the Python class
overrides it.  pybind11 remembers the answer "not overridden" (per class) only when
it finds the name bound to a C++ function; when the name is simply missing, the
failed attribute lookup is repeated on every call: ~1 us per Python system per
query, about 5 % of the scan simulation's time.  ``CellLeafSystem`` binds the name
to the C++ base's ``GetWitnessFunctions``: pybind11 then records that there is no
Python override, and the C++ default runs, as before (no witness functions).  The
attribute is never called (tests/test_diagram.py checks that the scan diagram's
systems report no witness functions and that it simulates).

None of the systems deriving from it declares witness functions: one that does
must derive from ``LeafSystem`` itself.
"""

from __future__ import annotations

from pydrake.systems.framework import LeafSystem


class CellLeafSystem(LeafSystem):
    """``LeafSystem`` without witness functions, cheap to query (module docstring)."""

    # A C++ function under the override's name: pybind11's "not overridden" mark.
    DoGetWitnessFunctions = LeafSystem.GetWitnessFunctions


__all__ = ["CellLeafSystem"]
