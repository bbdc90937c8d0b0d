"""The run directory: files, CSV columns named as DESIGN.md sect. 8, and a trajectory.csv that
the model itself reproduces (its ball columns re-integrated from its plate columns)."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import yaml

from ballbal.config import default_experiment
from ballbal.model.ball import ball_derivative
from ballbal.model.state import INPUT_NAMES, OUTPUT_NAMES, state_names
from ballbal.sim.closed_loop import simulate
from ballbal.sim.output import CSV_FLOAT_FORMAT, trajectory_columns, write_csv, write_run


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    e = default_experiment(simulation={"duration": 3.0},
                           initial={"x_B": 0.08, "y_B": -0.05, "dx_B": 0.1, "alpha_y": 0.05},
                           noise={"outlier_rate": 0.05, "dropout_rate": 0.05},
                           controller={"q": {"dx_P": 1.0, "dy_P": 1.0, "ddx_P": 0.01,
                                             "ddy_P": 0.01}})
    result = simulate(e)
    return write_run(result, tmp_path_factory.mktemp("runs")), result


def test_run_directory_holds_every_file(run_dir):
    directory, result = run_dir
    for name in ("experiment.yaml", "design.json", "trajectory.csv", "metrics.json", "ball.png",
                 "plate.png", "estimate.png", "path.png"):
        assert (directory / name).stat().st_size > 0, name
    resolved = yaml.safe_load((directory / "experiment.yaml").read_text())
    assert resolved["ball"]["radius"] == 0.122 and resolved["ball"]["inertia"] == 0.0093
    assert resolved["estimator"]["measurement_noise_ball"] == 0.015
    assert json.loads((directory / "design.json").read_text())["experiment_hash"] == \
        result.experiment.design_hash
    metrics = json.loads((directory / "metrics.json").read_text())
    assert metrics["ball_on_plate"] is True and metrics["stable"] is True
    assert metrics["linear"]["ball_on_plate"] is True
    assert metrics["run"]["outliers_injected"] == int(result.errors.outlier.sum()) > 0
    assert metrics["rejected_total_count"] == result.counters["jump"] + result.counters["innovation"]


def test_csv_columns_follow_the_state_names(run_dir):
    directory, result = run_dir
    table = pd.read_csv(directory / "trajectory.csv")
    names = state_names(True)
    expected = (["t", *names, *INPUT_NAMES] + [f"meas_{n}" for n in OUTPUT_NAMES]
                + [f"est_{n}" for n in names] + [f"lin_{n}" for n in names])
    assert set(expected) <= set(table.columns)
    assert len(table) == len(result.t) == 301  # 3 s at 100 Hz
    np.testing.assert_allclose(np.diff(table["t"]), 0.01, atol=1e-12)
    # the held columns: measurement of frame k from t_k on; dropped frames are empty
    frame = table["frame"].to_numpy()
    np.testing.assert_allclose(table["meas_x_B"], result.measurements[frame, 5], rtol=1e-8)
    assert table["meas_x_B"].isna().sum() == 2 * int(result.errors.dropout[:-1].sum()) + int(
        result.errors.dropout[-1])
    assert set(table["ball_status"]) <= {"absent", "fused", "too_old", "jump", "innovation"}


def _pandas_csv(columns, path):
    pd.DataFrame(columns).to_csv(path, index=False, float_format=CSV_FLOAT_FORMAT)
    return path.read_bytes()


def test_the_trajectory_is_written_byte_for_byte_as_pandas_writes_it(run_dir, tmp_path):
    _, result = run_dir
    columns = trajectory_columns(result)
    assert np.isnan(columns["meas_x_B"]).any()  # dropped frames: empty fields
    write_csv(columns, tmp_path / "ours.csv")
    assert (tmp_path / "ours.csv").read_bytes() == _pandas_csv(columns, tmp_path / "pandas.csv")


def test_the_csv_writer_matches_pandas_on_awkward_values(tmp_path):
    columns = {"x": np.array([-0.0, np.inf, -np.inf, np.nan, 1e-300, 123456789.123, 0.1, 1e22]),
               "y": np.arange(8, dtype=np.int64) - 3, "f32": np.linspace(0, 1, 8, dtype=np.float32),
               "s": np.array(["fused", "absent", "", "jump", "a b", "x", "y", "z"], dtype=object)}
    write_csv(columns, tmp_path / "ours.csv")
    assert (tmp_path / "ours.csv").read_bytes() == _pandas_csv(columns, tmp_path / "pandas.csv")
    with pytest.raises(ValueError, match="quoting"):
        write_csv({"s": np.array(["a,b"], dtype=object)}, tmp_path / "bad.csv")

def _hermite5(t0, t1, y0, y1, t):
    """Quintic Hermite through (q, dq, ddq) at t0 and t1, evaluated with its two derivatives."""
    h = t1 - t0
    s = (t - t0) / h
    basis = np.array([
        [1 - 10 * s**3 + 15 * s**4 - 6 * s**5, s - 6 * s**3 + 8 * s**4 - 3 * s**5,
         0.5 * (s**2 - 3 * s**3 + 3 * s**4 - s**5), 10 * s**3 - 15 * s**4 + 6 * s**5,
         -4 * s**3 + 7 * s**4 - 3 * s**5, 0.5 * (s**3 - 2 * s**4 + s**5)]])
    d = np.array([[-30 * s**2 + 60 * s**3 - 30 * s**4, 1 - 18 * s**2 + 32 * s**3 - 15 * s**4,
                   0.5 * (2 * s - 9 * s**2 + 12 * s**3 - 5 * s**4), 30 * s**2 - 60 * s**3 + 30 * s**4,
                   -12 * s**2 + 28 * s**3 - 15 * s**4, 0.5 * (3 * s**2 - 8 * s**3 + 5 * s**4)]]) / h
    dd = np.array([[-60 * s + 180 * s**2 - 120 * s**3, -36 * s + 96 * s**2 - 60 * s**3,
                    0.5 * (2 - 18 * s + 36 * s**2 - 20 * s**3), 60 * s - 180 * s**2 + 120 * s**3,
                    -24 * s + 84 * s**2 - 60 * s**3, 0.5 * (6 * s - 24 * s**2 + 20 * s**3)]]) / h**2
    q0, dq0, ddq0 = y0
    q1, dq1, ddq1 = y1
    values = np.stack([q0, h * dq0, h**2 * ddq0, q1, h * dq1, h**2 * ddq1])
    return (basis @ values)[0], (d @ values)[0], (dd @ values)[0]


def _reintegrate(table, params, start, stop, shift=0):
    """RK4 of the ball columns from row ``start`` to ``stop``, driven by the plate columns."""
    pose = table[["x_P", "y_P", "z_P", "alpha_x", "alpha_y"]].to_numpy()
    rate = table[["dx_P", "dy_P", "dz_P", "dalpha_x", "dalpha_y"]].to_numpy()
    acc = table[["ddx_P", "ddy_P", "ddz_P", "ddalpha_x", "ddalpha_y"]].to_numpy()
    t = table["t"].to_numpy()
    ball = table[["x_B", "y_B", "dx_B", "dy_B", "sigma"]].to_numpy()[start].copy()

    def plate(i, tau):
        j = i + shift
        q, dq, ddq = _hermite5(t[i], t[i + 1], (pose[j], rate[j], acc[j]),
                               (pose[j + 1], rate[j + 1], acc[j + 1]), tau)
        return np.concatenate([q, dq, ddq])

    for i in range(start, stop):
        h = t[i + 1] - t[i]
        mid = plate(i, t[i] + h / 2)
        k1 = ball_derivative(ball, plate(i, t[i]), params)
        k2 = ball_derivative(ball + h / 2 * k1, mid, params)
        k3 = ball_derivative(ball + h / 2 * k2, mid, params)
        k4 = ball_derivative(ball + h * k3, plate(i, t[i + 1]), params)
        ball = ball + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ball, table[["x_B", "y_B", "dx_B", "dy_B", "sigma"]].to_numpy()[stop]


def test_csv_ball_columns_integrate_the_model_driven_by_the_plate_columns(run_dir):
    directory, result = run_dir
    table = pd.read_csv(directory / "trajectory.csv")
    params = result.experiment.model_params
    start, stop = 20, 120  # 0.2 s .. 1.2 s: the ball rolls ~10 cm while the plate tilts
    mine, csv = _reintegrate(table, params, start, stop)
    travelled = abs(csv[0] - table["x_B"][start]) + abs(csv[1] - table["y_B"][start])
    assert travelled > 0.02
    np.testing.assert_allclose(mine[:2], csv[:2], atol=2e-6)   # m, after 1 s
    np.testing.assert_allclose(mine[2:4], csv[2:4], atol=2e-5)  # m/s
    # a plate one sample (10 ms) out of step with the ball does not reproduce it
    shifted, _ = _reintegrate(table, params, start, stop, shift=1)
    assert np.max(np.abs(shifted[:2] - csv[:2])) > 50 * 2e-6
