"""Fill numba's on-disk cache before the tests, once, on every core.

The kernels are ``@numba.njit(cache=True)``: each compiles on first use and is then
loaded from ``__pycache__``.  A fresh clone has no cache, so without this step every
pytest-xdist worker (and some CLI subprocesses) compiles the same kernels again on
first call (~1-2 min of CPU on two cores; the planners' ``_forward`` alone ~10 s a
signature).  Here each signature is compiled once, the signatures spread over the
cores (a lock keeps two saves into one kernel's cache index apart), and the tests
then only load.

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
import contextlib
import fcntl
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


@contextlib.contextmanager
def _index_lock(disp):
    """Hold an flock for the kernel's cache index while one signature is saved: numba
    reads the index, adds its entry and writes it back, so two processes saving two
    signatures of one kernel at once could lose one (or pair an entry with the other's
    code).  Under the lock each save sees the other's entry."""
    index = getattr(getattr(disp._cache, "_cache_file", None), "_index_path", None)  # numba internals
    if index is None or not Path(index).parent.is_dir():
        yield
        return
    fd = os.open(Path(index).parent, os.O_RDONLY)  # the cache folder itself: no lock file left
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)


def _compile(task):
    module, name, text = task
    t0 = time.perf_counter()
    try:
        disp = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as err:
        return module, name, 0, time.perf_counter() - t0, [f"gone ({err})"]
    save = disp._cache.save_overload

    def locked_save(sig, data):
        with _index_lock(disp):
            save(sig, data)

    disp._cache.save_overload = locked_save
    try:
        disp.compile(eval(text, _type_namespace()))
    except Exception as err:  # a stale signature: the tests compile what they need
        return module, name, 0, time.perf_counter() - t0, [f"stale signature {text[:60]}...: {type(err).__name__}"]
    finally:
        disp._cache.save_overload = save
    return module, name, 1, time.perf_counter() - t0, []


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
    # One task a signature, the longest first (the DP kernels of the planners and the bound).
    slow = ("_forward", "_relaxed_dp", "_backward", "_node_cost_kernel", "_decide", "_judge", "_pause_sources")
    tasks = sorted(((m, n, t) for (m, n), texts in sigs.items() for t in texts),
                   key=lambda t: slow.index(t[1]) if t[1] in slow else len(slow))
    t0 = time.perf_counter()
    with mp.get_context("fork").Pool(processes) as pool:
        results = list(pool.imap_unordered(_compile, tasks))
    wall = time.perf_counter() - t0
    n = sum(r[2] for r in results)
    longest = sorted(results, key=lambda r: -r[3])[:3]
    print(f"numba warm-up: {n} signatures of {len({r[:2] for r in results})} kernels ready in {wall:.1f} s on "
          f"{processes} processes (longest: {', '.join(f'{r[1]} {r[3]:.1f} s' for r in longest)})")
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
