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


#: Calls a small ballbal kernel (compiling it, or loading it from the cache) and prints whether
#: it was loaded (cache hits) or compiled (misses). With "bypass", compiles without waiting for
#: the kernel's lock (as the neighbour holding it would).
_CALL_KERNEL = """
import sys
import numpy as np
import ballbal._numba as nb
from ballbal.vision.silhouette import _find_root
if sys.argv[1:] == ["bypass"]:
    nb._HELD.add("ballbal.vision.silhouette._find_root")
print("calling", flush=True)
assert _find_root(np.arange(4), 3) == 3
print(sum(_find_root.stats.cache_hits.values()), sum(_find_root.stats.cache_misses.values()))
"""


def test_a_kernel_compiled_by_a_neighbour_is_waited_for_and_loaded_not_compiled_again(tmp_path):
    """Two processes on one empty cache: while the kernel's compile lock is held (by a
    neighbour compiling it), a process calling the kernel waits, then loads what the neighbour
    left in the cache (a cache hit, no compilation of its own)."""
    import fcntl

    cache = tmp_path / "cache"
    (cache / "locks").mkdir(parents=True)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(NUMBA_CACHE_DIR=str(cache), PYTHONPATH=str(PACKAGE.parent))
    with open(cache / "locks" / "ballbal.vision.silhouette._find_root.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        waiting = subprocess.Popen([sys.executable, "-c", _CALL_KERNEL], env=env,
                                   stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert waiting.stdout.readline().strip() == "calling"
            neighbour = subprocess.run([sys.executable, "-c", _CALL_KERNEL, "bypass"], env=env,
                                       capture_output=True, text=True, timeout=300)
            assert neighbour.returncode == 0, neighbour.stderr
            assert neighbour.stdout.split()[1:] == ["0", "1"]  # the neighbour compiled it
            assert waiting.poll() is None  # still waiting for the lock
        except BaseException:
            waiting.kill()
            raise
        fcntl.flock(lock, fcntl.LOCK_UN)
    out, err = waiting.communicate(timeout=300)
    assert waiting.returncode == 0, err
    assert out.split() == ["1", "0"]  # loaded from the cache, not compiled
