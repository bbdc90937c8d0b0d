"""numba, imported with ballbal's compiled-code cache set up: every module that compiles
kernels imports numba from here (``from ballbal._numba import numba``), never directly.

numba checks a cached kernel against its own file only: a kernel whose callee (in another file)
changed would run stale machine code. One cache directory per version of the files that use
numba rules that out (an edit elsewhere keeps the cache). The directory is named here, when the
first kernel module is imported, so commands that compile nothing neither hash the sources nor
import numba. The user's own ``NUMBA_CACHE_DIR`` is left alone; old directories under
``~/.cache/ballbal`` may be deleted at any time.

The kernels are optimised at LLVM level 1 (:data:`OPTIMISATION_LEVEL`), not numba's default 3,
unless the user sets ``NUMBA_OPT``: measured on the embedded default (``benchmarks/bench_compile.py``
and a 60 s ``simulate`` of ``push.yaml``), level 1 compiles the first run in 71 CPU s instead
of 107 and runs the closed loop as fast (0.22 vs 0.28 CPU s); the virtual camera renders a frame
in 0.94 ms median at level 1 and 0.91 ms at level 3 (``bench_vision``); level 0 runs the loop
14x slower.
The level is part of the cache directory's name: numba's own cache index does not record it.

Processes sharing one cache compile each kernel once: a command and the child compiling its
estimator, a run and its virtual rig, a sweep's workers, test workers. numba alone lets each
compile what is not in the cache yet, side by side; here ``Dispatcher.compile`` of a ballbal
kernel holds a lock file per kernel beside the cache (:func:`compile_lock`), so a neighbour
waits for it and loads the kernel instead of compiling it again.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import sys
from pathlib import Path

PACKAGE = Path(__file__).parent


def sources_digest(package: Path = PACKAGE) -> str:
    """A hash (16 hex digits) of the names and contents of the package's files that use numba."""
    digest = hashlib.sha1()
    for path in sorted(package.rglob("*.py")):
        source = path.read_bytes()
        if b"numba" in source:
            digest.update(path.relative_to(package).as_posix().encode())
            digest.update(source)
    return digest.hexdigest()[:16]


#: LLVM optimisation level of ballbal's kernels when the user sets no ``NUMBA_OPT``.
OPTIMISATION_LEVEL = "1"


def compiled_code_cache() -> str:
    """The cache directory of compiled kernels: the user's ``NUMBA_CACHE_DIR`` if set, else
    ``$XDG_CACHE_HOME/ballbal/numba-<digest>-o<level>`` (``~/.cache`` without
    ``XDG_CACHE_HOME``; the level is ``NUMBA_OPT``'s, else :data:`OPTIMISATION_LEVEL`)."""
    if "NUMBA_CACHE_DIR" in os.environ:
        return os.environ["NUMBA_CACHE_DIR"]
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "ballbal"
    level = os.environ.get("NUMBA_OPT", OPTIMISATION_LEVEL)
    return str(base / f"numba-{sources_digest()}-o{level}")


_numba_was_loaded = "numba" in sys.modules
os.environ["NUMBA_CACHE_DIR"] = compiled_code_cache()
os.environ.setdefault("NUMBA_OPT", OPTIMISATION_LEVEL)

import numba  # noqa: E402  (after the cache directory is set: numba reads it on import)
from numba.core.compiler_lock import global_compiler_lock  # noqa: E402
from numba.core.dispatcher import Dispatcher  # noqa: E402

if _numba_was_loaded:  # imported before ballbal's kernels: read the directory again
    numba.core.config.reload_config()

#: Kernels whose compile lock this process holds (a kernel compiled while compiling itself, for
#: another signature, must not wait for its own lock).
_HELD: set[str] = set()


@contextlib.contextmanager
def compile_lock(name: str):
    """Held while the kernel ``name`` is compiled into the cache (``NUMBA_CACHE_DIR``), by
    whichever process does it: another process compiling the same kernel waits here and then
    finds it in the cache. Where file locks are not available nothing is held (each process
    compiles its own)."""
    try:
        import fcntl

        folder = Path(os.environ["NUMBA_CACHE_DIR"]) / "locks"
        folder.mkdir(parents=True, exist_ok=True)
        lock = open(folder / f"{name}.lock", "w")
    except (ImportError, OSError, KeyError):
        yield
        return
    with lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX)
        except OSError:
            pass
        yield


def _compile_once_per_cache(compile_):
    """``Dispatcher.compile`` for ballbal's cached kernels: a signature not compiled in this
    process yet is compiled under the kernel's :func:`compile_lock`, so that processes on one
    cache (a command and its rig or its sweep's workers, test workers) compile each kernel
    once; numba's own compile then loads what a neighbour left in the cache. numba's compiler
    lock is taken first, so threads of one process never wait for each other's file locks."""

    @functools.wraps(compile_)
    def compile(self, sig):
        module = self.py_func.__module__
        if not (module == "ballbal" or module.startswith("ballbal.")) or not _cache_enabled(self):
            return compile_(self, sig)
        with global_compiler_lock:
            args, _ = numba.core.sigutils.normalize_signature(sig)
            name = f"{self.py_func.__module__}.{self.py_func.__qualname__}"
            if tuple(args) in self.overloads or name in _HELD:
                return compile_(self, sig)
            with compile_lock(name):
                _HELD.add(name)
                try:
                    return compile_(self, sig)
                finally:
                    _HELD.discard(name)

    return compile


def _cache_enabled(dispatcher) -> bool:
    """True for a dispatcher with an on-disk cache (``cache=True``)."""
    return not isinstance(dispatcher._cache, numba.core.caching.NullCache)


if not getattr(Dispatcher.compile, "_ballbal", False):
    Dispatcher.compile = _compile_once_per_cache(Dispatcher.compile)
    Dispatcher.compile._ballbal = True

__all__ = ["compile_lock", "numba"]
