"""Compiled code is cached per version of the sources that use numba (no stale kernels)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import ballbal

PACKAGE = Path(ballbal.__file__).parent

#: Imports numba the way ballbal's kernel modules do, and prints the cache directory numba got.
PRINT_CACHE_DIR = "import ballbal._numba, numba; print(numba.config.CACHE_DIR)"


def _cache_dir(env: dict[str, str], cwd: Path | None = None) -> str:
    out = subprocess.run([sys.executable, "-c", PRINT_CACHE_DIR], env=env, capture_output=True,
                         text=True, check=True, cwd=cwd)
    return out.stdout.strip()


def _copy_env(pythonpath: Path, **extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(PYTHONPATH=str(pythonpath), **extra)
    return env


def test_a_changed_kernel_source_gets_a_new_cache_and_other_edits_keep_it(tmp_path):
    copy = tmp_path / "src"
    shutil.copytree(PACKAGE, copy / "ballbal", ignore=shutil.ignore_patterns("__pycache__"))
    env = _copy_env(copy, XDG_CACHE_HOME=str(tmp_path / "cache"))
    first = _cache_dir(env, cwd=copy)
    assert first.startswith(str(tmp_path / "cache" / "ballbal" / "numba-"))
    with open(copy / "ballbal" / "cli.py", "a") as f:  # no numba in it
        f.write("\n# an edit\n")
    assert _cache_dir(env, cwd=copy) == first
    with open(copy / "ballbal" / "model" / "plant.py", "a") as f:  # compiled kernels
        f.write("\n# an edit\n")
    assert _cache_dir(env, cwd=copy) != first


def test_the_users_numba_cache_dir_is_kept(tmp_path):
    mine = str(tmp_path / "mine")
    assert _cache_dir({**os.environ, "NUMBA_CACHE_DIR": mine}) == mine


def test_numba_imported_before_ballbal_still_gets_the_cache(tmp_path):
    env = _copy_env(PACKAGE.parent, XDG_CACHE_HOME=str(tmp_path / "cache"))
    out = subprocess.run([sys.executable, "-c", "import numba; " + PRINT_CACHE_DIR], env=env,
                         capture_output=True, text=True, check=True)
    assert out.stdout.strip().startswith(str(tmp_path / "cache" / "ballbal" / "numba-"))


def test_kernels_are_optimised_at_level_1_unless_the_user_says_otherwise(tmp_path):
    env = _copy_env(PACKAGE.parent, XDG_CACHE_HOME=str(tmp_path / "cache"))
    env.pop("NUMBA_OPT", None)
    probe = "import ballbal._numba, numba; print(int(numba.config.OPT), numba.config.CACHE_DIR)"

    def level_and_directory(**extra: str) -> tuple[str, str]:
        out = subprocess.run([sys.executable, "-c", probe], env={**env, **extra},
                             capture_output=True, text=True, check=True)
        level, directory = out.stdout.split()
        return level, directory

    level, default_dir = level_and_directory()
    assert level == "1" and default_dir.endswith("-o1")
    level, own_dir = level_and_directory(NUMBA_OPT="3")
    assert level == "3" and own_dir.endswith("-o3")
    assert own_dir.rsplit("-", 1)[0] == default_dir.rsplit("-", 1)[0]  # same sources
