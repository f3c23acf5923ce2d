"""Atomic outputs: a file (or a whole run's folder) appears complete or not at all.

Every writer in the project goes through here, so an interrupted run never leaves a
half-written file, a 0-byte ``.tmp`` or a folder that mixes two runs:

- :func:`atomic_path` yields a temporary path next to the target (for libraries that
  write by file name: ``np.savez``, ``savefig``); on success it is renamed onto the
  target, on error removed;
- :func:`write_text` / :func:`write_bytes` for data in hand;
- :func:`run_folder` writes a whole run into a fresh temporary folder beside the
  target folder and swaps it in at the end (the old contents go only then).

Files get the permissions a plain ``open()`` would give (0666 less the umask), not
``mkstemp``'s 0600.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(target, suffix: str | None = None):
    """Yield a temporary path in the target's folder; rename it onto ``target`` on
    success.  ``suffix`` (default: the target's own) keeps libraries that pick the
    format from the extension happy."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    suffix = target.suffix if suffix is None else suffix
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.", suffix=f".tmp{suffix}")
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_bytes(target, data: bytes) -> Path:
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)
    return Path(target)


def write_text(target, text: str) -> Path:
    return write_bytes(target, text.encode("utf-8"))


class RunFolder:
    """A run's outputs, written into ``staging`` and swapped onto ``target`` by
    :func:`run_folder`.  ``path(name)`` is where to write the file ``name``."""

    def __init__(self, target: Path, staging: Path):
        self.target, self.staging = target, staging

    def path(self, name: str) -> Path:
        p = self.staging / name
        p.parent.mkdir(parents=True, exist_ok=True)
        return p

    def final(self, name: str) -> Path:
        """Where ``name`` will be once the run is swapped in (for messages)."""
        return self.target / name


@contextlib.contextmanager
def run_folder(target, replace_note=print):
    """Write a run into a fresh folder beside ``target`` and swap it in on success.

    An existing non-empty ``target`` is replaced whole (its previous contents are
    named through ``replace_note``), so a folder never mixes two runs; an interrupted
    run leaves ``target`` as it was and no staging folder behind.
    """
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.run-"))
    os.chmod(staging, 0o777 & ~_umask())
    try:
        yield RunFolder(target, staging)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    old = None
    if target.exists():
        if not target.is_dir():
            shutil.rmtree(staging, ignore_errors=True)
            raise ValueError(f"{target}: output folder exists and is not a folder")
        previous = sorted(p.name for p in target.iterdir())
        if previous and replace_note is not None:
            shown = ", ".join(previous[:6]) + (f", ... ({len(previous)} entries)" if len(previous) > 6 else "")
            replace_note(f"replacing the previous contents of {target}/: {shown}")
        old = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.old-"))
        os.rmdir(old)
        os.replace(target, old)
    os.replace(staging, target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
