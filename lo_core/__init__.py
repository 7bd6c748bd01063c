"""lo_core: the LiDAR odometry building blocks, data model and metrics of lo-bench."""

import functools
import hashlib
import os
import sys
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

try:
    __version__ = version("lo-bench")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0+unknown"


@functools.cache
def source_digest() -> str:
    """sha256 over lo_core's source files (their paths and bytes): what a cached kernel or a stored
    experiment's runs were made by."""
    digest = hashlib.sha256()
    package = Path(__file__).parent
    for path in sorted(package.rglob("*.py")):
        digest.update(path.relative_to(package).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def numba_cache_dir() -> str:
    """Where Numba caches lo_core's kernels: a folder named after a digest of lo_core's source,
    under ``NUMBA_CACHE_DIR`` (default ``~/.cache/lobench/numba``).

    Numba checks a cached kernel only against its own file, so a kernel that calls one from
    another module (the simulator's scan kernels call its motion) would load machine code built
    from that module's old version: scans rendered with the old motion and new ground truth.
    """
    name = f"lo_core-{source_digest()[:16]}"
    root = os.environ.get("NUMBA_CACHE_DIR")
    if root and Path(root).name == name:  # set by a parent process running this same source
        return root
    default = os.path.join(os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "lobench", "numba")
    return os.path.join(root or default, name)


def _use_numba_cache_dir() -> None:
    path = numba_cache_dir()
    os.environ["NUMBA_CACHE_DIR"] = path  # read when numba is first imported, here or in a child
    if "numba" in sys.modules:  # imported before lo_core: its config is already read
        from numba.core import config

        config.CACHE_DIR = path


_use_numba_cache_dir()
