"""Virtual rig benchmark: render time, physics step, camera-link latency, KRC cycle jitter.

    python benchmarks/bench_virtual_rig.py [--seconds 20]

Peers: the reference renderer ``vision.render.BallScene`` (render), the same RK4 written with
``model.ball.ball_derivative`` in Python (physics), the same 650 kB stereo frame pushed through a
local stream socket (camera link), and the rig with its cameras at 1 Hz (KRC jitter).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import socket
import struct
import time

import numpy as np

from ballbal.config import default_experiment
from ballbal.model.ball import ball_derivative
from ballbal.packaged import VIRTUAL_RIG_CALIBRATION
from ballbal.rig.virtual.ball import VirtualBall
from ballbal.rig.virtual.camera_link import CameraLinkReader, CameraLinkWriter
from ballbal.rig.virtual.cameras import surface_frame
from ballbal.rig.virtual.process import start_virtual_rig
from ballbal.rig.virtual.render import VirtualCamera
from ballbal.rig.virtual.rig import VirtualRigSettings
from ballbal.robot import fri_protocol as fp
from ballbal.robot.fri_thread import FriClient
from ballbal.robot.transport import UdpTransport
from ballbal.vision.calib_file import load_stereo_rig
from ballbal.vision.render import BallScene, SceneLook, clutter_texture

H, W = 493, 659


def _ms(values) -> str:
    p50, p99 = np.percentile(np.asarray(values) * 1e3, [50, 99])
    return f"p50 {p50:.3f} ms, p99 {p99:.3f} ms"


def bench_render() -> None:
    cameras = load_stereo_rig(VIRTUAL_RIG_CALIBRATION)
    look = SceneLook()
    floor = clutter_texture(look, np.random.default_rng(1))
    fast = [VirtualCamera(c, look, floor, np.random.default_rng(2)) for c in cameras]
    ref = [BallScene(c, look, floor, np.random.default_rng(2)) for c in cameras]
    params = default_experiment().model_params
    rng = np.random.default_rng(3)
    poses = [np.array([0.6, 0.0, 0.5, *rng.uniform(-0.05, 0.05, 2)]) for _ in range(40)]
    plates = [surface_frame(q, params.plate.pivot_depth) for q in poses]
    balls = [p[:3, :3] @ np.array([*rng.uniform(-0.2, 0.2, 2), 0.122]) + p[:3, 3] for p in plates]

    def pair_times(render, n):
        wall, cpu = [], []
        for plate, ball in list(zip(plates, balls))[:n]:
            t, c = time.perf_counter(), time.thread_time()
            render(ball, plate)
            wall.append(time.perf_counter() - t)
            cpu.append(time.thread_time() - c)
        return wall, cpu

    [c.render(balls[0], plates[0], 0.122) for c in fast]  # load the compiled code
    ours, ours_cpu = pair_times(lambda b, p: [c.render(b, p, 0.122) for c in fast], 40)
    theirs, theirs_cpu = pair_times(lambda b, p: [s.render(b, p, 0.122) for s in ref], 10)
    print(f"render, one stereo pair: virtual rig {_ms(ours)} (CPU p50 "
          f"{np.median(ours_cpu) * 1e3:.1f} ms); reference BallScene {_ms(theirs)} (CPU p50 "
          f"{np.median(theirs_cpu) * 1e3:.1f} ms); CPU ratio "
          f"{np.median(theirs_cpu) / np.median(ours_cpu):.1f}x")


def bench_physics() -> None:
    params = default_experiment().model_params
    ball = VirtualBall(params, substeps=2)
    plate0, plate1 = np.zeros(15), np.zeros(15)
    plate1[4] = plate0[4] = 0.01
    ball.place(0.0, 0.0, plate0)
    n = 20000
    t = time.perf_counter()
    for _ in range(n):
        ball.step(plate0, plate1, 0.002)
        if ball.state is None:
            ball.place(0.0, 0.0, plate0)
    ours = (time.perf_counter() - t) / n
    state, dt, m = np.zeros(5), 0.001, 500
    t = time.perf_counter()
    for _ in range(m):  # the same two RK4 steps per tick in Python
        for _ in range(2):
            k1 = ball_derivative(state, plate0, ball.params)
            k2 = ball_derivative(state + 0.5 * dt * k1, plate0, ball.params)
            k3 = ball_derivative(state + 0.5 * dt * k2, plate0, ball.params)
            k4 = ball_derivative(state + dt * k3, plate0, ball.params)
            state = state + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    theirs = (time.perf_counter() - t) / m
    print(f"physics, one 2 ms KRC tick (2 RK4 steps, 2 kHz): {ours * 1e6:.1f} us; "
          f"Python RK4 on ball_derivative {theirs * 1e6:.1f} us; ratio {theirs / ours:.1f}x")


def _writer(name: str, n: int, ready) -> None:
    left = np.random.default_rng(0).integers(0, 256, (H, W), dtype=np.uint8)
    with CameraLinkWriter(name) as writer:
        ready.set()
        time.sleep(0.5)
        for k in range(n):
            writer.publish(k, time.monotonic(), left, left)
            time.sleep(0.02)
        time.sleep(0.5)


def _stream_writer(port: int, n: int) -> None:
    frame = np.random.default_rng(0).integers(0, 256, 2 * H * W, dtype=np.uint8).tobytes()
    with socket.create_connection(("127.0.0.1", port)) as sock:
        time.sleep(0.5)
        for _ in range(n):
            sock.sendall(struct.pack("<d", time.monotonic()) + frame)
            time.sleep(0.02)


def bench_link(n: int = 500) -> None:
    name = f"ballbal-bench-{os.getpid()}"
    ready = mp.Event()
    proc = mp.Process(target=_writer, args=(name, n, ready))
    proc.start()
    ready.wait(10)
    reader = CameraLinkReader(name)
    ours = []
    while len(ours) < n and (frame := reader.read(2.0)) is not None:
        ours.append(time.monotonic() - frame.capture_time)
    reader.close()
    proc.join()
    server = socket.create_server(("127.0.0.1", 0))
    proc = mp.Process(target=_stream_writer, args=(server.getsockname()[1], n))
    proc.start()
    conn, _ = server.accept()
    size, theirs = 8 + 2 * H * W, []
    buf = bytearray(size)
    for _ in range(n):
        view, got = memoryview(buf), 0
        while got < size:
            got += conn.recv_into(view[got:], size - got)
        stamp = struct.unpack_from("<d", buf)[0]
        np.frombuffer(buf, np.uint8, 2 * H * W, 8).copy()
        theirs.append(time.monotonic() - stamp)
    conn.close()
    server.close()
    proc.join()
    print(f"camera link, publish -> frame in the reader (other process, 50 Hz): shared memory "
          f"{_ms(ours)}; TCP stream of the same 650 kB {_ms(theirs)}; p99 ratio "
          f"{np.percentile(theirs, 99) / np.percentile(ours, 99):.1f}x")


def bench_krc(seconds: float) -> None:
    for label, rate in (("cameras at 50 Hz", 50.0), ("cameras at 1 Hz (peer)", 1.0)):
        transport = UdpTransport(("127.0.0.1", 0), peer=("127.0.0.1", None))
        settings = VirtualRigSettings(frame_rate_hz=rate)
        with start_virtual_rig(None, settings, client_port=transport.local_address[1],
                               duration=seconds + 30) as rig:
            client = FriClient(transport).start()
            client.wait_for(lambda f: f.state == fp.FriState.MON, 10.0)
            client.session.request_command_mode()
            client.wait_for(lambda f: f.state == fp.FriState.CMD, 10.0)
            before = rig.status()
            time.sleep(seconds)
            status = rig.status()
            stats = client.session.statistics()
            client.stop()
        transport.close()
        jitter, render = status["cycle_jitter"], status["render_time"]
        counts = {k: status["krc_counts"][k] - before["krc_counts"][k]
                  for k in ("sent", "answered", "missed", "late")}
        print(f"KRC cycle jitter |interval - 2 ms|, {label}: p50 {jitter['p50'] * 1e3:.3f} ms, "
              f"p99 {jitter['p99'] * 1e3:.3f} ms, max {jitter['max'] * 1e3:.3f} ms; "
              f"render p50 {render['p50'] * 1e3:.1f} ms; client answer p99 "
              f"{stats.turnaround_p99 * 1e3:.3f} ms; {json.dumps(counts)}; "
              f"camera {json.dumps(status['camera_counts'])}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="KRC jitter run length, s")
    args = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    bench_render()
    bench_physics()
    bench_link()
    bench_krc(args.seconds)


if __name__ == "__main__":
    main()
