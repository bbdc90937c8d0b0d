"""Sweeps: the value forms and their mistakes, the points, and the Dask engine on a local
cluster of two workers (127.0.0.1): its rows are those of ``simulate``, and a sweep started
again computes only the runs it lacks."""

from __future__ import annotations

import math
import shutil

import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from ballbal.cli import app
from ballbal.config import default_experiment
from ballbal.errors import UserError
from ballbal.sim import sweep as sweep_engine
from ballbal.sim.batch import KEYS, batch_experiment
from ballbal.sim.closed_loop import simulate
from ballbal.sim.event_metrics import summarise
from ballbal.sim.output import ball_estimation_rms, event_responses_of
from ballbal.sim.sweep import SweepStore, missing_tasks, run_sweep
from ballbal.sim.sweep_grid import (grid_size, parse_axes, parse_axis, point_experiment,
                                    point_values, sweep_points)


# --- the values ---------------------------------------------------------------------------------

def test_a_b_n_is_n_evenly_spaced_values_integers_where_a_and_b_are():
    assert parse_axis("ball.mass=0.7:1.3:7").values == pytest.approx(
        (0.7, 0.8, 0.9, 1.0, 1.1, 1.2, 1.3))
    frames = parse_axis("delay.ball_frames=2:5:4").values
    assert frames == (2, 3, 4, 5) and all(type(v) is int for v in frames)
    assert all(type(v) is float for v in parse_axis("delay.ball_frames=2:3:3").values)
    assert parse_axis("initial.x_B=-0.1:0.1:1").values == (-0.1,)


def test_a_list_is_yaml_scalars():
    axis = parse_axis("x=1, 2.5 ,ekf,true,-3e-2")
    assert axis.values == (1, 2.5, "ekf", True, -0.03)
    assert [type(v) for v in axis.values] == [int, float, str, bool, float]
    assert parse_axis("model.variant=thesis").values == ("thesis",)


def test_a_range_is_for_a_random_sample_only():
    axis = parse_axis("ball.mass=0.5~1.5", sample=True)
    assert axis.is_range and (axis.low, axis.high) == (0.5, 1.5) and not axis.integer
    assert parse_axis("delay.ball_frames=1~4", sample=True).integer
    with pytest.raises(UserError, match=r"^--set ball.mass=0.5~1.5: a range a~b is drawn from "
                                        r"in a random sample only \(--sample N\)"):
        parse_axis("ball.mass=0.5~1.5")


@pytest.mark.parametrize("item, message", [
    ("ball.mass", "expected KEY=VALUES"),
    ("=1,2", "expected KEY=VALUES"),
    ("ball..mass=1", "is not a dotted key path"),
    ("ball.mass=", "no values"),
    ("ball.mass=1:2:0", "a:b:n needs a whole number of values n in"),
    ("ball.mass=1:2:2.5", "a:b:n needs a whole number of values n in"),
    ("ball.mass=a:2:3", "start 'a' is not a number"),
    ("ball.mass=1:true:3", "end 'true' is not a number"),
    ("ball.mass=1,,2", "'' is not a value"),
    ("ball.mass=1,[2]", "'[2]' is not a value"),
    ("ball.mass=1,.nan", "'.nan' is not a value"),
    ("ball.mass=1,2,1", "a value is given twice"),
    ("ball.mass=2~1", "the range needs low < high"),
    ("ball.mass=x~1", "low end 'x' is not a number"),
])
def test_a_malformed_set_is_one_user_error_naming_it(item, message):
    with pytest.raises(UserError) as caught:
        parse_axis(item, sample=True)
    text = str(caught.value)
    assert text.startswith(f"--set {item.strip()}: ") and message in text
    assert "\n" not in text


def test_a_key_swept_twice_or_inside_another_is_refused():
    with pytest.raises(UserError, match="--set ball.mass: swept twice"):
        parse_axes(["ball.mass=1,2", "ball.mass=3"])
    with pytest.raises(UserError, match=r"--set ball.mass: swept twice \(also --set ball="):
        parse_axes(["ball=basketball,gymnastic", "ball.mass=1,2"])
    with pytest.raises(UserError, match="nothing to sweep"):
        parse_axes([])


# --- the points ---------------------------------------------------------------------------------

def test_the_grid_is_the_product_first_key_slowest():
    axes = parse_axes(["a=1,2,3", "b=x,y", "c=0:1:4"])
    assert grid_size(axes) == 24
    points = point_values(axes)
    assert len(points) == 24
    assert points[0] == {"a": 1, "b": "x", "c": 0.0}
    assert points[1] == {"a": 1, "b": "x", "c": pytest.approx(1 / 3)}
    assert points[4] == {"a": 1, "b": "y", "c": 0.0}
    assert points[-1] == {"a": 3, "b": "y", "c": 1.0}
    assert len({tuple(p.values()) for p in points}) == 24


def test_a_random_sample_is_seeded_and_inside_its_ranges():
    axes = parse_axes(["m=0.5~1.5", "k=1~3", "v=a,b"], sample=50)
    one, two = point_values(axes, 50, 7), point_values(axes, 50, 7)
    assert one == two and one != point_values(axes, 50, 8)
    assert all(0.5 <= p["m"] <= 1.5 and p["k"] in (1, 2, 3) and p["v"] in "ab" for p in one)
    assert {p["k"] for p in one} == {1, 2, 3} and type(one[0]["k"]) is int


def test_a_point_puts_its_values_at_their_keys_in_the_resolved_experiment():
    base = default_experiment(disturbances={"pushes": [{"time": 1.0, "dv": [0.2, 0.0]}]})
    e = point_experiment(base, {"ball.mass": 0.7, "delay.ball_frames": 5,
                                "controller.q.x_B": 80.0, "initial.x_B": 0.05,
                                "disturbances.pushes.0.dv.1": -0.1})
    assert e.ball.mass == 0.7 and e.ball.radius == base.ball.radius
    assert e.delay.ball_frames == 5 and e.estimator.ball_delay_frames == 5
    assert e.controller.state_weights["x_B"] == 80.0
    assert e.initial == {"x_B": 0.05}
    assert e.disturbances.pushes[0].dv == (0.2, -0.1)
    assert point_experiment(base, {"ball": "gymnastic"}).ball.name == "gymnastic"
    assert point_experiment(base, {}).to_dict() == base.to_dict()


@pytest.mark.parametrize("values, message", [
    ({"ball.mas": 1.0}, "--set ball.mas=1.0: <defaults>: ball.mas: unknown key; allowed: "),
    ({"balls.mass": 1.0}, "--set balls.mass=1.0: the experiment has no key 'balls'; keys there:"),
    ({"ball.mass": -1.0}, "--set ball.mass=-1.0: <defaults>: ball.mass: must be a finite "
                          "number > 0"),
    ({"ball.mass.x": 1.0}, "--set ball.mass.x=1.0: ball.mass is the value 0.94, it has no key"),
    ({"disturbances.pushes.0.dv": 1.0}, "disturbances.pushes is an empty list"),
    ({"robot.poles.3": -5.0}, "robot.poles is a list of 3 items; name one by its index 0..2"),
    ({"delay.ball_frames": 2.5}, "delay.ball_frames: expected an integer, got 2.5"),
])
def test_a_bad_key_or_value_is_one_line_naming_them(values, message):
    with pytest.raises(UserError) as caught:
        point_experiment(default_experiment(), values)
    assert message in str(caught.value) and "\n" not in str(caught.value)


def test_every_point_is_validated_before_any_run():
    base = default_experiment()
    with pytest.raises(UserError, match=r"--set noise.ball_std=-0.01: .*noise.ball_std: "):
        sweep_points(base, ["noise.ball_std=0.01:-0.01:3"], seeds=2)  # the last point
    with pytest.raises(UserError, match=r"--set delay.ball_frames=60: .*delay.ball_frames"):
        sweep_points(base, ["delay.ball_frames=1~60"], sample=3)  # an end, never drawn
    points = sweep_points(base, ["ball.mass=0.8,1.0", "delay.ball_frames=2:4:3"], seeds=3)
    assert len(points.experiments) == 6 and len(set(points.ids)) == 6
    assert points.run_seeds(0) == [0, 1, 2]
    again = sweep_points(base, ["ball.mass=0.8,1.0", "delay.ball_frames=2:4:3"], seeds=3)
    assert again.definition_id == points.definition_id
    assert sweep_points(base, ["ball.mass=0.8,1.0", "delay.ball_frames=2:4:3"],
                        seeds=4).definition_id != points.definition_id


def test_a_point_s_runs_are_cut_into_tasks_of_at_most_seeds_per_task():
    points = sweep_points(default_experiment(), ["ball.mass=0.8,1.0"], seeds=25)
    tasks = missing_tasks(points, {(0, 3)})
    assert [(p, len(s)) for p, s in tasks] == [(0, 10), (0, 10), (0, 4), (1, 10), (1, 10),
                                               (1, 5)]
    assert 3 not in [s for p, seeds in tasks if p == 0 for s in seeds]


# --- the engine ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def client():
    with sweep_engine.dask_client(None, 2) as c:  # local, 127.0.0.1
        yield c


def _tiny():
    base = default_experiment(simulation={"duration": 1.5}, initial={"x_B": 0.05},
                              disturbances={"pushes": [{"time": 0.5, "dv": [0.1, 0.0]}]},
                              metrics={"band_m": 0.01})
    return sweep_points(base, ["disturbances.pushes.0.dv.0=0.1,0.3"], seeds=2)


def test_a_sweep_s_rows_are_the_runs_of_simulate(client, tmp_path):
    points = _tiny()
    run = run_sweep(points, tmp_path / "s", client)
    assert (run.computed, run.tasks, run.total, run.workers) == (4, 2, 4, 2)
    rows = run.table.to_pylist()
    assert [(r["point"], r["seed"]) for r in rows] == [(0, 0), (0, 1), (1, 0), (1, 1)]
    for row in rows:
        e = points.experiments[row["point"]]
        result = simulate(batch_experiment(e), seed=row["seed"])
        expected = result.metrics.to_dict() | summarise(event_responses_of(result)) | {
            "ball_estimation_rms_m": ball_estimation_rms(result)}
        for key in KEYS:
            want = math.nan if expected[key] is None else expected[key]
            np.testing.assert_allclose(row[key], want, rtol=1e-12, err_msg=key)
        assert row["disturbances.pushes.0.dv.0"] == e.disturbances.pushes[0].dv[0]
        assert row["ball_on_plate"] == expected["ball_on_plate"]
        assert row["events"] == 1
        assert row["success"] == (expected["ball_on_plate"] and result.completed
                                  and expected["settled"] and expected["all_recovered"])
        assert row["simulated_s"] == pytest.approx(1.5)
    assert rows[0]["rms_error_m"] != rows[1]["rms_error_m"]  # the seeds differ
    assert rows[0]["max_peak_excursion_m"] < rows[2]["max_peak_excursion_m"]  # the push grows
    assert (tmp_path / "s" / "sweep.yaml").exists()
    assert not list((tmp_path / "s" / "parts").iterdir())  # merged


def test_a_sweep_started_again_computes_only_the_missing_runs(client, tmp_path):
    points, directory = _tiny(), tmp_path / "s"
    full = run_sweep(points, directory, client).table
    again = run_sweep(points, directory, client)
    assert (again.computed, again.tasks) == (0, 0)
    # a kill before the merge: some rows in a part file only, the others never run
    merged = directory / "runs.parquet"
    shutil.move(merged, directory / "parts" / "part-000000.parquet")
    pq.write_table(full.take([0, 3]), directory / "parts" / "part-000000.parquet")
    lines = []
    resumed = run_sweep(points, directory, client, status=lines.append)
    assert (resumed.computed, resumed.tasks) == (2, 2)
    assert lines[0] == f"resuming: 2 of 4 runs already in {directory}"
    pd.testing.assert_frame_equal(resumed.table.to_pandas(), full.to_pandas())
    # rows deleted from runs.parquet
    pq.write_table(full.take([1]), merged)
    assert run_sweep(points, directory, client).computed == 3


def test_a_sweep_stopped_early_keeps_its_finished_rows(client, tmp_path):
    points, directory = _tiny(), tmp_path / "s"

    def ctrl_c(fraction):
        raise KeyboardInterrupt

    with pytest.raises(sweep_engine.SweepInterrupted) as caught:
        run_sweep(points, directory, client, progress=ctrl_c)
    assert (caught.value.done, caught.value.total) == (2, 4)  # the first task's two runs
    assert str(caught.value) == (f"interrupted: 2 of 4 runs kept in {directory}; run the same "
                                 f"command with --out {directory} to compute the rest")
    assert not (directory / "runs.parquet").exists()
    rest = run_sweep(points, directory, client)
    assert (rest.computed, rest.tasks, rest.table.num_rows) == (2, 1, 4)


def _sigint_disposition():
    import signal

    return signal.getsignal(signal.SIGINT) is signal.SIG_IGN


def test_the_local_workers_leave_a_ctrl_c_to_the_sweep(client):
    import signal

    assert set(client.run(_sigint_disposition).values()) == {True}  # ignored in the workers
    assert signal.getsignal(signal.SIGINT) is not signal.SIG_IGN  # not here


def test_scheduler_names_an_existing_cluster(client, tmp_path):
    address = client.scheduler_info()["address"]
    assert address.startswith("tcp://127.0.0.1:")
    with sweep_engine.dask_client(address, workers=1) as other:
        run = run_sweep(_tiny(), tmp_path / "s", other)
    assert (run.workers, run.computed) == (2, 4)  # the cluster's two workers, not one


def test_a_worker_with_dask_s_malloc_setting_is_told(monkeypatch):
    monkeypatch.setenv(sweep_engine.TRIM_VARIABLE, "65536")
    wall, trim = sweep_engine.warm_worker(_tiny().experiments[0])
    assert trim == "65536" and wall > 0
    monkeypatch.delenv(sweep_engine.TRIM_VARIABLE)
    assert sweep_engine.warm_worker(_tiny().experiments[0])[1] is None


def test_a_key_of_words_or_of_numbers_and_words_is_a_text_column(tmp_path):
    points = sweep_points(default_experiment(), ["ball=basketball,gymnastic",
                                                 "delay.ball_frames=2,3"])
    store = SweepStore(tmp_path, points)
    store.open()
    assert store.text_keys == {"ball"}
    assert sweep_engine._column_type([1, "two"]) == "string"
    assert sweep_engine._column_type([1, 2.5]) == "double"
    row = {"values": [None] * len(KEYS), "on": True, "completed": True, "seconds": 1.0,
           "settled": True, "events": 0, "all_recovered": True}
    store.append([sweep_engine.flat_row(points, 3, 0, row, store.text_keys)])
    kept = store.read().to_pylist()
    assert [(r["point"], r["ball"], r["delay.ball_frames"], r["success"]) for r in kept] == [
        (3, "gymnastic", 3, True)]
    assert math.isnan(kept[0]["rms_error_m"])
    assert store.done() == {(3, 0)}


def test_a_directory_of_another_sweep_is_refused_before_any_run(tmp_path):
    points = _tiny()
    SweepStore(tmp_path, points).open()
    other = sweep_points(points.base, ["disturbances.pushes.0.dv.0=0.1,0.2"], seeds=2)
    with pytest.raises(UserError, match=f"--out: {tmp_path} holds another sweep"):
        SweepStore(tmp_path, other).check()


def test_the_command_writes_runs_summary_and_figures(client, tmp_path, monkeypatch):
    from contextlib import contextmanager

    @contextmanager
    def shared(scheduler, workers):
        yield client

    monkeypatch.setattr(sweep_engine, "dask_client", shared)
    experiment = tmp_path / "e.yaml"
    experiment.write_text("name: tiny\nsimulation: {duration: 1.0}\ninitial: {x_B: 0.05}\n")
    out = tmp_path / "out"
    result = CliRunner().invoke(app, ["sweep", str(experiment), "--set", "ball.mass=0.8,1.0",
                                      "--set", "delay.ball_frames=2,3", "--seeds", "2",
                                      "--out", str(out), "--csv"])
    assert result.exit_code == 0, result.stderr
    assert "tiny: 4 points x 2 seeds = 8 runs over ball.mass, delay.ball_frames" in result.stdout
    names = {p.name for p in out.iterdir()}
    assert {"runs.parquet", "runs.csv", "sweep.yaml", "summary.txt",
            "sweep_success_rate.png", "sweep_rms_error_m.png"} <= names
    table = pq.read_table(out / "runs.parquet")
    assert table.num_rows == 8 and table.schema.field("delay.ball_frames").type == "int64"
    summary = (out / "summary.txt").read_text().splitlines()
    assert len(summary) == 3 + 4  # header, blank, column names, a line per point
