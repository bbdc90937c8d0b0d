"""`ballbal run` / `ballbal analyze`: what the commands pass on, and the refusals before any
socket is opened or any robot is commanded (one line, exit code 1)."""

from __future__ import annotations

import pytest
import typer
from typer.testing import CliRunner

from ballbal import cli_rig
from ballbal.rig.runtime import run as rig_run

runner = CliRunner()


@pytest.fixture()
def app():
    app = typer.Typer(pretty_exceptions_enable=False)
    cli_rig.register(app)

    @app.command()
    def _noop() -> None:  # a second command keeps typer from flattening the app
        pass

    return app


def one_line_error(result, *fragments):
    assert result.exit_code == 1, result.output
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), result.output
    assert "Traceback" not in result.output
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


@pytest.fixture()
def no_sockets(monkeypatch):
    """Fail the test if a run gets as far as binding the FRI port."""
    def refuse(*args, **kwargs):
        raise AssertionError("a refused run must not open the FRI socket")
    monkeypatch.setattr("ballbal.robot.transport.UdpTransport", refuse)


def test_run_passes_its_options_on(app, monkeypatch, tmp_path):
    seen = {}

    def fake(experiment, **kwargs):
        seen.update(kwargs, experiment=experiment)
        return rig_run.RunOutcome(tmp_path, "duration reached", True, {})

    monkeypatch.setattr(rig_run, "execute_run", fake)
    result = runner.invoke(app, ["run", "--duration", "3", "--out", str(tmp_path),
                                 "--no-status", "--no-figures"])
    assert result.exit_code == 0, result.output
    assert seen["rig"] == "virtual" and seen["duration"] == 3.0 and seen["out"] == tmp_path
    assert seen["experiment"] is None and not seen["confirm"] and not seen["shadow"]
    assert seen["status"] is False
    assert "plate levelled" in result.output


def test_lockstep_is_passed_on(app, monkeypatch, tmp_path):
    seen = {}

    def fake(experiment, **kwargs):
        seen.update(kwargs)
        return rig_run.RunOutcome(tmp_path, "duration reached", True, {})

    monkeypatch.setattr(rig_run, "execute_run", fake)
    result = runner.invoke(app, ["run", "--lockstep", "--out", str(tmp_path), "--no-status"])
    assert result.exit_code == 0, result.output
    assert seen["lockstep"] is True and seen["rig"] == "virtual"


def test_lockstep_is_refused_on_the_real_rig(app, no_sockets):
    one_line_error(runner.invoke(app, ["run", "--rig", "real", "--lockstep",
                                       "--i-understand-the-robot-moves",
                                       "--krc-address", "10.0.0.2"]),
                   "--lockstep: only with --rig virtual")


def test_real_rig_needs_the_confirmation(app, no_sockets):
    one_line_error(runner.invoke(app, ["run", "--rig", "real", "--krc-address", "10.0.0.2"]),
                   "--i-understand-the-robot-moves")


def test_a_shadow_run_on_the_real_rig_needs_no_confirmation(app, no_sockets):
    """--shadow never commands, so the confirmation is not asked for; the KRC's address is."""
    one_line_error(runner.invoke(app, ["run", "--rig", "real", "--shadow"]), "--krc-address")


def test_real_rig_needs_the_krc_address(app, no_sockets):
    one_line_error(runner.invoke(app, ["run", "--rig", "real", "--i-understand-the-robot-moves"]),
                   "--krc-address")


def test_real_rig_refuses_the_virtual_calibration(app, no_sockets):
    one_line_error(runner.invoke(app, ["run", "--rig", "real", "--i-understand-the-robot-moves",
                                       "--krc-address", "10.0.0.2", "--camera-left", "0",
                                       "--camera-right", "1"]),
                   "virtual rig's calibration")


def test_real_rig_refuses_a_design_of_another_experiment(app, no_sockets, tmp_path):
    from ballbal.config import default_experiment
    from ballbal.control.design import design_experiment
    from ballbal.designs import save_design

    other = design_experiment(default_experiment("gymnastic"))
    path = save_design(other, tmp_path / "design.json")
    one_line_error(runner.invoke(app, ["run", "--rig", "real", "--i-understand-the-robot-moves",
                                       "--krc-address", "10.0.0.2", "--design", str(path)]),
                   "experiment_hash", "another experiment")


def test_unknown_rig_and_bad_rig_section(app, no_sockets, tmp_path):
    one_line_error(runner.invoke(app, ["run", "--rig", "simulated"]), "--rig", "virtual, real")
    experiment = tmp_path / "exp.yaml"
    experiment.write_text("name: x\nrig: {fri: {client_port: 70000}}\n")
    one_line_error(runner.invoke(app, ["run", str(experiment)]), "rig.fri.client_port")
    experiment.write_text("name: x\nrig: {virtual: {latency: -1}}\n")
    one_line_error(runner.invoke(app, ["run", str(experiment)]), "rig.virtual.latency")


def test_analyze_of_a_directory_without_a_journal(app, tmp_path):
    one_line_error(runner.invoke(app, ["analyze", str(tmp_path)]), "not a run directory")


def test_analyze_prints_the_delay(app, monkeypatch, tmp_path):
    monkeypatch.setattr("ballbal.rig.analysis.analyze.analyze_run",
                        lambda directory, figures: {"vision_delay_s": 0.0612,
                                                    "configured_delay_s": None})
    result = runner.invoke(app, ["analyze", str(tmp_path), "--no-figures"])
    assert result.exit_code == 0, result.output
    assert "vision_delay_s: 0.0612" in result.output and "configured_delay_s: None" in result.output


@pytest.mark.parametrize("address", ["10.0.0..2", "300.1.2.3", "krc.local", "::1"])
def test_a_bad_krc_address_is_one_line_naming_the_option(app, no_sockets, address):
    one_line_error(runner.invoke(app, ["run", "--rig", "real", "--i-understand-the-robot-moves",
                                       "--krc-address", address]),
                   "--krc-address", "not an IPv4 address", "192.168.0.20")


def test_a_krc_address_for_the_virtual_rig_is_refused(app, no_sockets):
    one_line_error(runner.invoke(app, ["run", "--krc-address", "10.0.0.2"]),
                   "--krc-address", "--rig real")


@pytest.mark.parametrize(("fri", "key", "allowed"), [
    ("{krc_host: 10.0.0..2}", "rig.fri.krc_host", "IPv4"),
    ("{client_host: 300.1.2.3}", "rig.fri.client_host", "IPv4"),
    ("{krc_port: 0}", "rig.fri.krc_port", "1..65535"),
    ("{client_port: -1}", "rig.fri.client_port", "0..65535"),
])
def test_bad_fri_hosts_and_ports_are_one_line_naming_the_key(app, no_sockets, tmp_path, fri,
                                                              key, allowed):
    experiment = tmp_path / "exp.yaml"
    experiment.write_text(f"name: x\nrig: {{fri: {fri}}}\n")
    one_line_error(runner.invoke(app, ["run", str(experiment)]), key, allowed)
