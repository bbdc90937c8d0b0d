"""``ballbal tune``: the study on Optuna (with a stand-in for the runs) and the command end to
end on a short push experiment."""

from __future__ import annotations

import math
import sys

import pandas as pd
import pytest
from typer.testing import CliRunner

from ballbal.cli import app
from ballbal.config import experiment_from_mapping, load_experiment
from ballbal.errors import UserError
from ballbal.sim.batch import KEYS
from ballbal.sim.tune import require_optuna, run_study, trial_rows, tuned_header
from ballbal.sim.tune_space import Bound, Objective, search_space

BASE = experiment_from_mapping({"name": "t", "ball": "basketball"}, "t.yaml")
SPACE = search_space(BASE, ["controller.q.x_B=1:10000:log"])


def fake_runs(experiment, seeds):
    """Rows whose recovery time is least at x_B = 1000 and whose tilt grows with x_B."""
    x_b = experiment.controller.state_weights["x_B"]
    recovery = 1.0 + (math.log10(x_b) - 3.0) ** 2
    rows = []
    for seed in seeds:
        values = {"max_recovery_time_s": recovery + 0.01 * seed, "max_tilt_rad": x_b / 20_000}
        rows.append({"values": [values.get(k) for k in KEYS], "on": x_b > 2.0,
                     "completed": True, "seconds": 2.0})
    return rows


def study(trials=16, seed=0, objective=Objective("max_recovery_time_s"), evaluate=fake_runs):
    ticks = iter(range(1000))
    return run_study(BASE, SPACE, objective, trials, 2, seed, evaluate=evaluate,
                     clock=lambda: float(next(ticks)))


def test_trial_0_is_the_base_and_the_best_is_no_worse():
    result = study()
    assert result.trials[0].values == {"controller.q.x_B": 50.0}
    assert result.seeds == (0, 1) and len(result.trials) == 16
    base, best = result.trials[0].score, result.trials[result.best].score
    assert base.objective == pytest.approx(1.0 + (math.log10(50) - 3) ** 2 + 0.005)
    assert best.objective < base.objective - 0.5  # TPE finds the valley at 1000
    assert result.simulated_s == 16 * 2 * 2.0 and result.wall_s == 1.0
    assert result.key_values(result.best) == result.trials[result.best].values


def test_a_study_is_reproducible_with_its_seed():
    values = [t.values for t in study(seed=3).trials]
    assert values == [t.values for t in study(seed=3).trials]
    assert values != [t.values for t in study(seed=4).trials]


def test_failed_and_bounded_trials_are_never_the_best():
    bounded = Objective("max_recovery_time_s", "max", (Bound("max_tilt_rad", 0.02),))
    result = study(trials=24, objective=bounded)
    statuses = {t.score.status for t in result.trials}
    assert {"ok", "bound", "failed"} <= statuses  # x_B > 400 tilts too much, < 2 drops
    best = result.trials[result.best]
    assert best.score.feasible and best.values["controller.q.x_B"] <= 400
    assert all(t.score.objective >= best.score.objective for t in result.trials
               if t.score.feasible)
    rows = trial_rows(result)
    assert [r["trial"] for r in rows] == list(range(24)) and rows[0]["role"] == "base"
    assert list(rows[0]) == ["trial", "role", "status", "controller.q.x_B", "objective",
                             "worst_max_tilt_rad", "failed_runs", "feasible", "best_so_far",
                             "note"]
    best_so_far = [r["best_so_far"] for r in rows]
    assert best_so_far == sorted(best_so_far, reverse=True)
    assert best_so_far[-1] == best.score.objective
    assert any(r["note"] == "ball lost in 2 of 2 runs" for r in rows)
    header = tuned_header(result, "t.yaml", 0)
    assert header[1] == ("objective: max of max_recovery_time_s over 2 seeds (0..1), worst run "
                         "max_tilt_rad<=0.02")
    assert header[2].startswith(f"value: {best.score.objective:.6g} (trial {result.best} of 24")


def test_an_error_in_a_trial_fails_it_but_in_the_base_stops_the_study():
    def design_fails_above_100(experiment, seeds):
        if experiment.controller.state_weights["x_B"] > 100:
            raise UserError("t.yaml: controller: no stabilising gain")
        return fake_runs(experiment, seeds)

    result = study(evaluate=design_fails_above_100)
    failed = [t for t in result.trials if t.error]
    assert failed and all(t.score.status == "failed" and t.score.failed_runs == 2
                          for t in failed)
    assert failed[0].error == "t.yaml: controller: no stabilising gain"

    def always_fails(experiment, seeds):
        raise UserError("t.yaml: controller: no stabilising gain")

    with pytest.raises(UserError, match="no stabilising gain"):
        study(evaluate=always_fails)


def test_a_missing_optuna_is_one_line_telling_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "optuna", None)
    with pytest.raises(UserError, match=r"^ballbal tune needs Optuna: pip install "
                                        r"'ballbal\[tune\]'"):
        require_optuna()


SHORT_PUSH = """\
name: short-push
ball: basketball
noise: {ball_std: 0.015, robot_std: 0.0001}
delay: {ball_frames: 3, robot_frames: 1}
simulation: {duration: 4.0, seed: 0}
disturbances:
  pushes: [{time: 1.0, dv: [0.2, 0.0]}]
metrics: {band_m: 0.005, event_band_m: 0.01}
"""


def test_the_command_writes_a_tuned_file_that_the_other_commands_take(tmp_path):
    experiment = tmp_path / "short-push.yaml"
    experiment.write_text(SHORT_PUSH)
    out = tmp_path / "tuned"
    runner = CliRunner()
    result = runner.invoke(app, [
        "tune", str(experiment), "--objective", "max_recovery_time_s",
        "--bound", "max_tilt_rad<=0.2", "--search", "controller.q.x_B,controller.q.y_B=5:500:log",
        "--set", "simulation.duration=3.5", "--trials", "5", "--seeds", "2", "--out", str(out)])
    assert result.exit_code == 0, result.stderr
    assert "tune short-push: 5 trials x 2 seeds = 10 runs, 35 s simulated" in result.stdout
    assert {p.name for p in out.iterdir()} == {"tuned.yaml", "trials.csv", "tune_history.png",
                                               "tune_params.png"}
    trials = pd.read_csv(out / "trials.csv")
    assert len(trials) == 5 and trials["role"].iloc[0] == "base"
    base = trials["objective"].iloc[0]
    assert trials["feasible"].iloc[0] and 0 < base < 2.5
    best = trials[trials["feasible"]]["objective"].min()
    assert best <= base and trials["best_so_far"].iloc[-1] == best
    text = (out / "tuned.yaml").read_text()
    assert text.startswith(f"# tuned by ballbal tune from {experiment}\n")
    assert "\nball: basketball\n" in text  # the file's own form, not the resolved experiment
    tuned = load_experiment(out / "tuned.yaml")
    chosen = trials.loc[trials["objective"] == best, "controller.q.x_B,controller.q.y_B"]
    assert tuned.name == "short-push-tuned" and tuned.simulation.duration == 3.5
    assert tuned.controller.state_weights["x_B"] == tuned.controller.state_weights["y_B"]
    assert tuned.controller.state_weights["x_B"] == pytest.approx(chosen.iloc[0])
    assert tuned.disturbances == load_experiment(experiment).disturbances
    simulated = runner.invoke(app, ["simulate", str(out / "tuned.yaml"), "--out",
                                    str(tmp_path / "runs")])
    assert simulated.exit_code == 0, simulated.stderr
    assert (tmp_path / "runs" / "short-push-tuned" / "metrics.json").exists()
