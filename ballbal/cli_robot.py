"""Robot commands: ``virtual-krc``, the simulated KUKA controller speaking FRI over UDP."""

from __future__ import annotations

from typing import Annotated

import typer

from ballbal.cli_common import report_user_errors
from ballbal.errors import UserError


def serve_virtual_krc(address: str, port: int, client_address: str, client_port: int,
                      cycle_ms: float, duration: float, seed: int,
                      realtime: bool = True) -> dict[str, int]:
    """Run a simulated KRC on ``address:port`` that talks to ``client_address:client_port``.

    ``realtime``: ask for SCHED_FIFO (one log line and normal priority if refused; the counters'
    ``realtime`` says which).

    Returns the run's counters. Raises :class:`UserError` for bad values or a busy port.
    """
    import numpy as np

    from ballbal.robot.krc_runner import run_krc
    from ballbal.robot.krc_sim import KrcConfig, KrcSimulator
    from ballbal.robot.transport import UdpTransport

    if not duration > 0:
        raise UserError(f"--duration: {duration} s; must be > 0")
    try:
        config = KrcConfig(cycle_time=cycle_ms / 1000.0)
    except ValueError as error:
        raise UserError(f"--cycle-ms: {cycle_ms}: {error}") from None
    try:
        transport = UdpTransport((address, port), peer=(client_address, client_port),
                                 reply_to_sender=False)
    except OSError as error:
        raise UserError(f"--address/--port: {error}") from None
    with transport:
        host, bound = transport.local_address
        print(f"virtual KRC on {host}:{bound} -> FRI client {client_address}:{client_port}, "
              f"cycle {cycle_ms:g} ms, for {duration:g} s", flush=True)
        simulator = KrcSimulator(config, np.random.default_rng(seed))
        counts = run_krc(simulator, transport, duration, realtime_priority=realtime)
    return counts


def register(app: typer.Typer) -> None:
    """Add the robot commands to ``app``."""

    @app.command("virtual-krc")
    @report_user_errors
    def virtual_krc(
        address: Annotated[str, typer.Option(help="Address the KRC binds.")] = "127.0.0.1",
        port: Annotated[int, typer.Option(help="UDP port the KRC binds (0: any free).")] = 49939,
        client_address: Annotated[str, typer.Option(help="FRI client's address.")] = "127.0.0.1",
        client_port: Annotated[int, typer.Option(help="FRI client's UDP port.")] = 49938,
        cycle_ms: Annotated[float, typer.Option(help="FRI cycle, ms (1..100).")] = 2.0,
        duration: Annotated[float, typer.Option(help="Run this long, s, then friClose.")] = 60.0,
        seed: Annotated[int, typer.Option(help="Seed of the measurement noise.")] = 0,
        realtime: Annotated[bool, typer.Option(
            help="Ask for real-time scheduling (SCHED_FIFO); without permission it says so "
                 "and runs at normal priority.")] = True,
    ) -> None:
        """Simulate the KUKA KRC: send FRI measurement packets, grade answers, move the plate."""
        counts = serve_virtual_krc(address, port, client_address, client_port, cycle_ms,
                                   duration, seed, realtime)
        print(" ".join(f"{key}={value}" for key, value in counts.items()))
