"""Writing a directory so that a failure leaves nothing behind."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def staged_directory(out: Path, replace: bool = False, create: bool = True) -> Iterator[Path]:
    """Yield a path beside ``out`` to write into; on success it becomes ``out``.

    An existing non-empty ``out`` is refused unless ``replace``, and is swapped
    out only once the new directory is complete. ``create=False`` leaves the
    yielded path absent, for writers that insist on creating it (rosbags).
    """
    out = Path(out)
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not replace:
        raise FileExistsError(f"{out} exists and is not empty")
    out.parent.mkdir(parents=True, exist_ok=True)
    staging_root = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    staged = staging_root / out.name
    try:
        if create:
            staged.mkdir()
        yield staged
        if out.exists():
            old = staging_root / f"{out.name}.old"
            os.replace(out, old)
        os.replace(staged, out)
    finally:
        shutil.rmtree(staging_root, ignore_errors=True)
