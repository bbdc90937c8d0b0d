"""The shipped files are package data, found from any directory; a user's own come first."""

from __future__ import annotations

import os
import subprocess
import sys
import zipfile

import pytest

from ballbal.config import load_ball, load_experiment
from ballbal.packaged import (BALLS_DIR, EXPERIMENTS_DIR, VIRTUAL_RIG_CALIBRATION, ball_presets,
                              find_ball_preset, find_experiment, shipped_experiments)


def test_the_shipped_files_are_inside_the_package():
    import ballbal

    package = BALLS_DIR.parents[1]
    assert package.resolve() == type(BALLS_DIR)(ballbal.__file__).parent.resolve()
    assert (BALLS_DIR / "basketball.yaml").is_file()
    assert (BALLS_DIR / "basketball.colour.yaml").is_file()
    assert VIRTUAL_RIG_CALIBRATION.is_file()
    assert "push.yaml" in shipped_experiments()


@pytest.mark.parametrize("name", ["experiments/push.yaml", "push.yaml", "push"])
def test_a_shipped_experiment_is_found_by_name_from_any_directory(tmp_path, monkeypatch, name):
    monkeypatch.chdir(tmp_path)
    assert find_experiment(name) == EXPERIMENTS_DIR / "push.yaml"
    assert load_experiment(name).name == "push"


def test_the_users_own_experiment_comes_first(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "experiments").mkdir()
    (tmp_path / "experiments" / "push.yaml").write_text("name: my-push\n")
    assert find_experiment("experiments/push.yaml").resolve() == (
        tmp_path / "experiments" / "push.yaml").resolve()
    assert load_experiment("experiments/push.yaml").name == "my-push"
    # a name that is nowhere stays as given, for the reader to report
    assert str(find_experiment("absent.yaml")) == "absent.yaml"
    assert find_experiment(tmp_path / "absent.yaml") == tmp_path / "absent.yaml"


def test_the_users_own_ball_preset_comes_first_and_is_listed(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert find_ball_preset("basketball") == BALLS_DIR / "basketball.yaml"
    assert find_ball_preset("mine") is None
    (tmp_path / "balls").mkdir()
    (tmp_path / "balls" / "mine.yaml").write_text("radius: 0.1\nmass: 0.5\ninertia: 0.002\n")
    (tmp_path / "balls" / "basketball.yaml").write_text("radius: 0.12\nmass: 0.6\ninertia: 0.006\n")
    assert ball_presets() == ["basketball", "gymnastic", "mine"]
    assert load_ball("mine").radius == 0.1
    assert load_ball("basketball").mass == 0.6  # the user's, not the shipped 0.94 kg


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    """ballbal's wheel, built from this checkout without the network (skipped outside a source
    checkout or without setuptools >= 68, the build requirement of pyproject.toml)."""
    root = BALLS_DIR.parents[2]
    if not (root / "pyproject.toml").is_file():
        pytest.skip("not a source checkout")
    try:
        import setuptools
        from packaging.version import Version
    except ImportError:
        pytest.skip("setuptools or packaging missing: the wheel cannot be built offline")
    if Version(setuptools.__version__) < Version("68"):
        pytest.skip(f"setuptools {setuptools.__version__} < 68 (pyproject's build requirement)")
    folder = tmp_path_factory.mktemp("wheel")
    build = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                            "-q", "-w", str(folder), str(root)], capture_output=True, text=True,
                           timeout=120)
    assert build.returncode == 0, build.stderr
    (built,) = folder.glob("ballbal-*.whl")
    return built


@pytest.mark.packaging
def test_a_wheel_carries_the_shipped_files(wheel):
    """The wheel a user installs holds every shipped file."""
    root = BALLS_DIR.parents[2]
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = {p.relative_to(root).as_posix()
               for folder in (BALLS_DIR, EXPERIMENTS_DIR, VIRTUAL_RIG_CALIBRATION.parent)
               for p in folder.iterdir() if p.is_file()}
    assert shipped and shipped <= names, sorted(shipped - names)


@pytest.mark.packaging
def test_the_installed_wheel_runs_the_main_job_from_an_empty_directory(wheel, tmp_path):
    """The README's main job (``ballbal simulate``, the embedded default) from the installed
    wheel, in an empty directory, with an empty compiled-code cache: the dependencies are this
    environment's, ballbal is the wheel's (installed into a folder of its own, first on the
    path), so nothing of the checkout is reachable."""
    site = tmp_path / "site"
    install = subprocess.run([sys.executable, "-m", "pip", "install", "--no-deps", "-q",
                              "--target", str(site), str(wheel)], capture_output=True,
                             text=True, timeout=120)
    assert install.returncode == 0, install.stderr
    empty = tmp_path / "work"
    empty.mkdir()
    env = {k: v for k, v in os.environ.items() if k not in ("NUMBA_CACHE_DIR", "PYTHONPATH")}
    env.update(PYTHONPATH=str(site), XDG_CACHE_HOME=str(tmp_path / "cache"), MPLBACKEND="Agg")
    where = subprocess.run([sys.executable, "-c", "import ballbal; print(ballbal.__file__)"],
                           cwd=empty, env=env, capture_output=True, text=True, check=True)
    assert where.stdout.strip().startswith(str(site)), where.stdout
    run = subprocess.run([sys.executable, "-m", "ballbal", "simulate"], cwd=empty, env=env,
                         capture_output=True, text=True, timeout=900)
    assert run.returncode == 0, run.stderr[-2000:]
    (out,) = (empty / "runs").iterdir()
    assert {"metrics.json", "experiment.yaml", "trajectory.csv"} <= {p.name for p in out.iterdir()}
    assert list(out.glob("*.png")), sorted(p.name for p in out.iterdir())
    assert "Traceback" not in run.stderr
