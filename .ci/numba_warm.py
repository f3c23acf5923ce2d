"""Fill numba's on-disk cache before the tests, once, on every core.

The kernels are ``@numba.njit(cache=True)``: each compiles on first use and is then
loaded from ``__pycache__``.  A fresh clone has no cache, so without this step every
pytest-xdist worker (and some CLI subprocesses) compiles the same kernels again on
first call (~1-2 min of CPU on two cores; the planners' ``_forward`` alone ~10 s a
signature).  Here each kernel is compiled once, the kernels spread over the cores
(all signatures of one kernel in one process: its cache index is one file), and the
tests then only load.

    python .ci/numba_warm.py            # compile the recorded signatures (make test does)
    python .ci/numba_warm.py --record   # after a test run: rewrite the signature list

The list (``numba-signatures.txt`` beside this file) is the argument types each
kernel was compiled for, read from the cache index after a test run.  It only saves
time: a signature the code no longer has is reported and skipped, a kernel or
signature missing from the list is compiled by the tests as before.  Nothing here
decides what a test sees.
"""

from __future__ import annotations

import argparse
import importlib
import multiprocessing as mp
import os
import pkgutil
import sys
import time
from collections import defaultdict
from pathlib import Path

LIST = Path(__file__).with_name("numba-signatures.txt")
PACKAGES = ("scancell.planning", "scancell.hardware", "scancell.scanning", "scancell.diagrams")


def _type_namespace() -> dict:
    from numba.core import types

    ns = {n: getattr(types, n) for n in dir(types) if isinstance(getattr(types, n), types.Type)}
    ns.update(Array=types.Array, bool=types.boolean)
    return ns


def _has_cache(disp) -> bool:
    from numba.core.caching import NullCache

    return not isinstance(disp._cache, NullCache)  # cache=True


def _kernels_of(module_name: str):
    """(name, dispatcher) of the module's own ``cache=True`` kernels."""
    from numba.core.registry import CPUDispatcher

    mod = importlib.import_module(module_name)
    return [(name, obj) for name, obj in vars(mod).items()
            if isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == module_name
            and obj.py_func.__qualname__ == name and _has_cache(obj)]


def _cached_kernels():
    """(module, name, dispatcher) of every ``cache=True`` kernel in the packages."""
    out = []
    for pkg_name in PACKAGES:
        pkg = importlib.import_module(pkg_name)
        for info in pkgutil.iter_modules(pkg.__path__, pkg_name + "."):
            out += [(info.name, name, disp) for name, disp in _kernels_of(info.name)]
    return out


def record() -> int:
    lines = []
    for module, name, disp in _cached_kernels():
        # The cache index lists every signature compiled (by any process) for this source.
        index = disp._cache._cache_file._load_index()  # numba internals: the record step only
        for key in sorted(index, key=repr):
            lines.append(f"{module} {name} {key[0]!r}")
    LIST.write_text("# module kernel argument-types, one compiled signature a line; written by\n"
                    "# `python .ci/numba_warm.py --record` from the numba cache after a test run.\n"
                    + "\n".join(lines) + "\n")
    print(f"numba warm-up: recorded {len(lines)} signatures of "
          f"{len({tuple(x.split()[:2]) for x in lines})} kernels in {LIST}")
    return 0


def _compile(task):
    module, name, sigs = task
    ns = _type_namespace()
    t0 = time.perf_counter()
    notes = []
    try:
        disp = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as err:
        return module, name, 0, time.perf_counter() - t0, [f"gone ({err})"]
    done = 0
    for text in sigs:
        try:
            disp.compile(eval(text, ns))
            done += 1
        except Exception as err:  # a stale signature: the tests compile what they need
            notes.append(f"stale signature {text[:60]}...: {type(err).__name__}")
    return module, name, done, time.perf_counter() - t0, notes


def warm(processes: int) -> int:
    if not LIST.exists():
        print(f"numba warm-up: no {LIST.name}; nothing to do")
        return 0
    sigs = defaultdict(list)
    for line in LIST.read_text().splitlines():
        if line.strip() and not line.startswith("#"):
            module, name, text = line.split(" ", 2)
            sigs[(module, name)].append(text)
    # The kernels' modules are imported here, before the fork: the workers only compile
    # (the venv may still be filling: make's install step runs this beside pip).
    later = []
    for module in sorted({m for m, _ in sigs}):
        try:
            importlib.import_module(module)
        except ImportError as err:  # e.g. pydrake not installed yet: the next pass
            later.append(f"{module} ({err.name})")
            sigs = {k: v for k, v in sigs.items() if k[0] != module}
    # Longest first (more signatures first, then the planners' big DP kernels).
    tasks = sorted(((m, n, s) for (m, n), s in sigs.items()), key=lambda t: (-len(t[2]), "optimal" not in t[0]))
    t0 = time.perf_counter()
    with mp.get_context("fork").Pool(processes) as pool:
        results = list(pool.imap_unordered(_compile, tasks))
    wall = time.perf_counter() - t0
    n = sum(r[2] for r in results)
    slow = sorted(results, key=lambda r: -r[3])[:3]
    print(f"numba warm-up: {n} signatures of {len(results)} kernels ready in {wall:.1f} s on {processes} "
          f"processes (slowest: {', '.join(f'{r[1]} {r[3]:.1f} s' for r in slow)})")
    for module, name, _, _, notes in results:
        for note in notes:
            print(f"numba warm-up: {module}.{name}: {note} (re-record the list)")
    if later:
        print(f"numba warm-up: not importable yet, left for later: {', '.join(later)}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--record", action="store_true", help="rewrite the signature list from the numba cache")
    ap.add_argument("-j", "--processes", type=int, default=len(os.sched_getaffinity(0)),
                    help="compile processes (default: the usable cores)")
    args = ap.parse_args(argv)
    return record() if args.record else warm(max(1, args.processes))


if __name__ == "__main__":
    sys.exit(main())
