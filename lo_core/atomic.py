"""Writing files and directories so that a failure leaves nothing half-written behind: everything
is written beside its target under a temporary name, then renamed into place in one step."""

from __future__ import annotations

import os
import secrets
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO


@contextmanager
def replaced_file(path: Path | str, binary: bool = True, durable: bool = False) -> Iterator[IO]:
    """Yield a file beside ``path`` to write; on success it replaces ``path``, on failure it is removed.

    ``durable`` flushes it to disk (fsync) before the rename, so a crash right after leaves the old
    file or the whole new one, never an empty name (what a cache needs)."""
    target = Path(path)
    temporary = target.with_name(f".{target.name}.{secrets.token_hex(6)}.tmp")
    # os.open rather than mkstemp: mode 0o666 lets the umask decide, as for open()
    descriptor = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
    try:
        with os.fdopen(descriptor, "wb" if binary else "w") as file:
            yield file
            if durable:
                file.flush()
                os.fsync(file.fileno())
        os.replace(temporary, target)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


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
