"""Numba's cache is keyed by all of lo_core's source, not only by each kernel's own file."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import lo_core

# the package at a path (an installed lo_core's finder would win over PYTHONPATH)
PRINT_DIR = """
import importlib.util, os, sys
spec = importlib.util.spec_from_file_location("lo_core", sys.argv[1], submodule_search_locations=[])
spec.loader.exec_module(importlib.util.module_from_spec(spec))
print(os.environ["NUMBA_CACHE_DIR"])
"""


def cache_dir_of(package_parent: Path, env: dict) -> str:
    init = package_parent / "lo_core" / "__init__.py"
    out = subprocess.run([sys.executable, "-c", PRINT_DIR, str(init)], env=env, capture_output=True, text=True,
                         check=True)
    return out.stdout.strip()


def test_changing_a_module_that_kernels_call_moves_the_cache(tmp_path):
    # scan_kernels.py inlines motion.py's motion_state: numba alone would keep the old machine code
    shutil.copytree(Path(lo_core.__file__).parent, tmp_path / "lo_core", ignore=shutil.ignore_patterns("__pycache__"))
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"} | {"XDG_CACHE_HOME": str(tmp_path / "xdg")}
    before = cache_dir_of(tmp_path, env)
    assert before.startswith(str(tmp_path / "xdg" / "lobench" / "numba" / "lo_core-"))
    assert cache_dir_of(tmp_path, env) == before  # the same source, the same cache
    with open(tmp_path / "lo_core" / "simulator" / "motion.py", "a") as f:
        f.write("\n# changed\n")
    after = cache_dir_of(tmp_path, env)
    assert after != before and Path(after).parent == Path(before).parent


def test_a_child_process_keeps_its_parents_cache_and_a_given_root_is_kept(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    here = Path(lo_core.__file__).parent.parent
    own = cache_dir_of(here, {**env, "NUMBA_CACHE_DIR": str(tmp_path / "numba")})
    assert Path(own).parent == tmp_path / "numba"  # under the root the user gave
    assert cache_dir_of(here, {**env, "NUMBA_CACHE_DIR": own}) == own  # not nested again in a child
