"""The line before the first compilation: shown on an empty cache, not when the cache is warm."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import ballbal

ROOT = Path(ballbal.__file__).parent.parent
KERNEL = """import numba

@numba.njit(cache=True)
def twice(x):
    return 2 * x
"""
RUN = ("from ballbal.compile_notice import announce_compiling; announce_compiling(); "
       "import kernel; assert kernel.twice(21) == 42")


def _stderr(tmp_path: Path) -> str:
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"),
               PYTHONPATH=os.pathsep.join([str(tmp_path), str(ROOT)]))
    done = subprocess.run([sys.executable, "-c", RUN], env=env, capture_output=True, text=True,
                          check=True, cwd=tmp_path)
    return done.stderr


def test_the_line_appears_before_compiling_and_not_on_a_warm_cache(tmp_path):
    (tmp_path / "kernel.py").write_text(KERNEL)
    cold = _stderr(tmp_path)
    assert "compiling ballbal's kernels for this machine, once" in cold
    assert str(tmp_path / "cache") in cold
    assert _stderr(tmp_path) == ""
