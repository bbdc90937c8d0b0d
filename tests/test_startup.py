"""The command line starts without the heavy libraries: each command imports what it uses."""

from __future__ import annotations

import json
import subprocess
import sys

#: Libraries that take tenths of a second to seconds to import.
HEAVY = ("numba", "scipy", "cv2", "matplotlib", "control", "pandas", "sympy", "dask",
         "distributed", "pyarrow")


def _modules_loaded_by(code: str) -> set[str]:
    out = subprocess.run([sys.executable, "-c", f"{code}\nimport json, sys\n"
                          "print(json.dumps(sorted(sys.modules)))"],
                         capture_output=True, text=True, check=True)
    return {name.partition(".")[0] for name in json.loads(out.stdout.splitlines()[-1])}


def test_the_command_line_imports_no_heavy_library():
    loaded = _modules_loaded_by("import ballbal.cli")
    assert "ballbal" in loaded  # the check sees what the import brought in
    assert sorted(loaded.intersection(HEAVY)) == []


def test_the_kernel_modules_bring_numba():  # the check above can fail
    assert "numba" in _modules_loaded_by("import ballbal.model.plant")


def test_reading_an_experiment_loads_no_kernel_and_designing_no_python_control():
    assert not {"numba", "control"} & _modules_loaded_by(
        "from ballbal.config import default_experiment; default_experiment()")
    assert "control" not in _modules_loaded_by(
        "from ballbal.config import default_experiment\n"
        "from ballbal.control.design import design_experiment\n"
        "design_experiment(default_experiment())")
