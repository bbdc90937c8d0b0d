"""The command line starts without the heavy libraries: each command imports what it uses."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

#: Libraries that take tenths of a second to seconds to import.
HEAVY = ("numba", "scipy", "cv2", "matplotlib", "control", "pandas", "sympy", "dask",
         "distributed", "pyarrow", "rerun")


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


def test_simulate_draws_its_figures_in_a_worker_and_imports_neither_matplotlib_nor_pandas(
        tmp_path):
    experiment = tmp_path / "short.yaml"
    experiment.write_text("name: short\nsimulation: {duration: 1.0}\ninitial: {x_B: 0.05}\n")
    loaded = _modules_loaded_by(
        "from pathlib import Path\nfrom ballbal.cli_sim import run_simulate\n"
        f"run_simulate(Path({str(experiment)!r}), None, Path({str(tmp_path)!r}), None, "
        "progress=False)")
    assert "numba" in loaded  # the check sees the simulation's imports
    assert not {"matplotlib", "pandas", "control", "cv2", "sympy", "dask"} & loaded
    for name in ("ball.png", "plate.png", "estimate.png", "path.png", "trajectory.csv"):
        assert (tmp_path / "short" / name).stat().st_size > 0, name


def test_the_entry_point_leaves_the_objects_to_the_os_and_keeps_the_exit_code(monkeypatch, tmp_path):
    import gc

    from ballbal.cli import main

    monkeypatch.setattr(sys, "argv", ["ballbal", "version"])
    try:
        with pytest.raises(SystemExit) as done:
            main()
        assert done.value.code in (0, None) and gc.get_freeze_count() > 0
    finally:
        gc.unfreeze()
    bad = subprocess.run([sys.executable, "-m", "ballbal", "design", str(tmp_path / "nope.yaml")],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and bad.stderr.startswith("error: EXPERIMENT: file ")
    assert len(bad.stderr.splitlines()) == 1  # flushed, once
