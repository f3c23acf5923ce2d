"""Reading NPZ files safely: the file is checked to be an NPZ, and every array's
header (dtype, shape) is read and checked against ``limits.MAX_ARRAY_BYTES``
before any array is loaded, so a small file that inflates to gigabytes, a text
file named ``.npz`` or an object array is a one-line error naming the file."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from scancell import limits


def array_headers(file, what: str = "NPZ") -> dict:
    """{name: (shape, dtype)} of the arrays in NPZ ``file``, from their headers only.
    ValueError naming the file when it is not an NPZ."""
    file = Path(file)
    try:
        with open(file, "rb") as f:
            head = f.read(64)
    except OSError as err:
        raise ValueError(f"{file}: cannot read ({err.strerror})") from None
    if not zipfile.is_zipfile(file):
        hint = " (it looks like text)" if head and all(32 <= b < 127 or b in b"\r\n\t" for b in head) else ""
        raise ValueError(f"{file}: not a {what}: the file is not an NPZ (a zip archive of .npy arrays){hint}; "
                         f"it starts {head[:16]!r}")
    out = {}
    try:
        with zipfile.ZipFile(file) as z:
            for info in z.infolist():
                if not info.filename.endswith(".npy"):
                    continue
                with z.open(info) as member:
                    version = np.lib.format.read_magic(member)
                    if version == (1, 0):
                        shape, _, dtype = np.lib.format.read_array_header_1_0(member)
                    else:
                        shape, _, dtype = np.lib.format.read_array_header_2_0(member)
                out[info.filename[:-4]] = (shape, dtype)
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as err:
        raise ValueError(f"{file}: not a {what}: damaged NPZ ({err})") from None
    return out


def load_npz(file, what: str = "NPZ"):
    """``np.load(file, allow_pickle=False)`` after checking every array's header:
    no object arrays, none larger than the MAX_ARRAY_BYTES limit."""
    file = Path(file)
    cap = limits.limit("MAX_ARRAY_BYTES", limits.MAX_ARRAY_BYTES)
    for name, (shape, dtype) in array_headers(file, what).items():
        if dtype.hasobject:
            raise ValueError(f"{file}: array '{name}' holds Python objects ({dtype}); a {what} has numbers only")
        nbytes = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize
        if nbytes > cap:
            raise ValueError(f"{file}: array '{name}' of shape {shape} ({dtype}) would take {nbytes / 2**20:,.0f} MB "
                             f"in memory, more than the limit of {cap / 2**20:,.0f} MB "
                             f"({limits.how_to_raise('MAX_ARRAY_BYTES')})")
    try:
        return np.load(file, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise ValueError(f"{file}: cannot read {what} ({err})") from None
