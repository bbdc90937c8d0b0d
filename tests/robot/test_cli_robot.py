"""``ballbal virtual-krc``: a separate process a client can talk to; bad options are one line."""

from __future__ import annotations

import subprocess
import sys

from typer.testing import CliRunner

from ballbal.cli import app
from ballbal.robot import fri_protocol as fp
from ballbal.robot.fri_thread import FriClient
from ballbal.robot.transport import UdpTransport


def test_virtual_krc_process_serves_a_client() -> None:
    with UdpTransport(("127.0.0.1", 0), peer=("127.0.0.1", None)) as transport:
        port = transport.local_address[1]
        process = subprocess.Popen(
            [sys.executable, "-m", "ballbal", "virtual-krc", "--port", "0", "--client-port",
             str(port), "--duration", "2.5", "--seed", "1"],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            with FriClient(transport) as client:
                assert client.wait_for(lambda f: f.quality == fp.FriQuality.PERFECT, 10.0)
                client.session.request_command_mode()
                assert client.wait_for(lambda f: f.state == fp.FriState.CMD, 2.0)
            out, err = process.communicate(timeout=15)
        finally:
            process.kill()
    assert process.returncode == 0, err
    assert "virtual KRC on 127.0.0.1:" in out and "faults=" in out


def test_bad_options_give_one_line_and_exit_1() -> None:
    runner = CliRunner()
    result = runner.invoke(app, ["virtual-krc", "--cycle-ms", "0.2", "--duration", "0.1"])
    assert result.exit_code == 1
    assert result.output.strip().startswith("error: --cycle-ms: 0.2:")
    assert len(result.output.strip().splitlines()) == 1
    result = runner.invoke(app, ["virtual-krc", "--address", "203.0.113.1", "--port", "0"])
    assert result.exit_code == 1 and "error: --address/--port: cannot bind" in result.output
