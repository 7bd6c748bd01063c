"""Where lo-bench keeps what it computes once and reuses: rendered scans, IMU graphs, Numba's lock.

(The data roots public datasets are read from are ``lo_core.datasets.base``'s.)
"""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    """``$LOBENCH_CACHE_DIR``, by default ``~/.cache/lobench``."""
    return Path(os.environ.get("LOBENCH_CACHE_DIR", Path.home() / ".cache" / "lobench"))
