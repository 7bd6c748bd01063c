"""Arrays cached on disk (rendered scans, IMU graphs): written durably, read with distrust.

A cache file is written to a temporary name beside it, flushed to disk (fsync) and renamed, so a
reader never sees half a file and a crash or power cut leaves either the old file or the new one.
A file that cannot be read whole (empty, truncated, not an npz, a field missing) is no file: the
caller computes its contents again and the rewrite replaces it. Concurrent writers need no lock: at
worst two compute the same file once each.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

from lo_core.atomic import replaced_file

#: what reading a damaged npz raises: an empty file (EOFError), a cut zip (BadZipFile), bytes that are
#: no npz (ValueError, OSError), a field missing (KeyError)
DAMAGED = (EOFError, zipfile.BadZipFile, ValueError, OSError, KeyError)


def read_arrays(path: Path, names: tuple[str, ...] | None = None) -> dict[str, np.ndarray] | None:
    """The arrays in ``path`` (all of ``names``, loaded now), or None if it is absent or damaged."""
    try:
        with np.load(path) as z:
            return {name: z[name] for name in (names or z.files)}
    except DAMAGED:
        return None


def write_arrays(path: Path, **arrays: np.ndarray) -> None:
    """``arrays`` as the npz ``path``, durably and atomically (see the module's docstring)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with replaced_file(path, durable=True) as f:
        np.savez(f, **arrays)
