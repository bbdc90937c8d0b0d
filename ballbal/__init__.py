"""ballbal: balancing a ball on a plate held by a robot arm, watched by two cameras.

Model, LQR design, EKF, stereo vision, a KUKA FRI 1.x client and a virtual rig, driven by YAML
experiments through the ``ballbal`` command line.
"""

import hashlib
import os
from pathlib import Path

__version__ = "0.1.0"


def _compiled_code_cache() -> None:
    """Keep numba's compiled code in a directory named after a hash of ballbal's sources.

    numba checks a cached kernel against its own file only: a kernel whose callee (in another
    file) changed would run stale machine code. One directory per version of the files that use
    numba rules that out (an edit elsewhere keeps the cache). The user's own ``NUMBA_CACHE_DIR``
    is left alone; old directories under ``~/.cache/ballbal`` may be deleted at any time.
    """
    if "NUMBA_CACHE_DIR" in os.environ:
        return
    package = Path(__file__).parent
    digest = hashlib.sha1()
    for path in sorted(package.rglob("*.py")):
        source = path.read_bytes()
        if b"numba" in source:
            digest.update(path.relative_to(package).as_posix().encode())
            digest.update(source)
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "ballbal"
    os.environ["NUMBA_CACHE_DIR"] = str(base / f"numba-{digest.hexdigest()[:16]}")


_compiled_code_cache()
