"""Compiled code is cached per version of the sources that use numba (no stale kernels)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import ballbal

PACKAGE = Path(ballbal.__file__).parent


def _cache_dir(pythonpath: Path, env_extra: dict[str, str]) -> str:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(PYTHONPATH=str(pythonpath), **env_extra)
    out = subprocess.run([sys.executable, "-c", "import ballbal, os; "
                          "print(os.environ['NUMBA_CACHE_DIR'])"],
                         env=env, capture_output=True, text=True, check=True, cwd=pythonpath)
    return out.stdout.strip()


def test_a_changed_kernel_source_gets_a_new_cache_and_other_edits_keep_it(tmp_path):
    copy = tmp_path / "src"
    shutil.copytree(PACKAGE, copy / "ballbal", ignore=shutil.ignore_patterns("__pycache__"))
    env = {"XDG_CACHE_HOME": str(tmp_path / "cache")}
    first = _cache_dir(copy, env)
    assert first.startswith(str(tmp_path / "cache" / "ballbal" / "numba-"))
    with open(copy / "ballbal" / "cli.py", "a") as f:  # no numba in it
        f.write("\n# an edit\n")
    assert _cache_dir(copy, env) == first
    with open(copy / "ballbal" / "model" / "plant.py", "a") as f:  # compiled kernels
        f.write("\n# an edit\n")
    assert _cache_dir(copy, env) != first


def test_the_users_numba_cache_dir_is_kept(tmp_path):
    mine = str(tmp_path / "mine")
    env = {k: v for k, v in os.environ.items()}
    env.update(NUMBA_CACHE_DIR=mine)
    out = subprocess.run([sys.executable, "-c", "import ballbal, os; "
                          "print(os.environ['NUMBA_CACHE_DIR'])"],
                         env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == mine
