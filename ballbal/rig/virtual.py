"""The virtual rig: simulated KRC + ball physics + two virtual cameras, in one process of its own.

What runs inside (``ballbal virtual-rig``, or :func:`ballbal.rig.virtual_process.start_virtual_rig`):

* **KRC** (thread ``krc``, SCHED_FIFO when permitted): :class:`~ballbal.robot.krc_sim.KrcSimulator`
  paced by :func:`~ballbal.robot.krc_sim.run_krc` on UDP 127.0.0.1, every FRI cycle. Its
  Cartesian pose q is the plate's pivot in W; at home the top surface's centre is at
  :data:`~ballbal.vision.render.PLATE_HOME_WORLD`, level.
* **Ball** (in the KRC thread, after every tick): the ``physical`` model of the experiment's ball
  and plate, integrated by RK4 at ``physics_rate_hz`` (>= 1 kHz) from the plate's actual pose,
  rate and acceleration (linear between two ticks). The ball state is in the plate frame P,
  relative to the plate the KRC moves. Off the plate (|x_B| or |y_B| > half size) it is gone.
* **Cameras** (thread ``camera``): at ``frame_rate_hz`` a snapshot of plate and ball is rendered
  into two Bayer frames with the shipped virtual-rig calibration (:mod:`virtual_camera`), and
  handed to thread ``publish``, which puts it on the camera link (:mod:`camera_link`) at capture
  time + ``latency`` (+ jitter). Rendering runs without the GIL, so the KRC keeps its cycle.
* **Faults**: scheduled in :class:`VirtualRigSettings` or sent at run time as JSON lines to the
  control socket (UDP 127.0.0.1), one object per datagram, each answered with a JSON object::

      {"fault": "blackout", "duration": 0.3}      no frames for 0.3 s from now
      {"fault": "dropout", "rate": 0.1}            each camera image lost with probability 0.1
      {"fault": "outlier", "rate": 0.05}           frames showing the ball somewhere else
      {"fault": "jitter", "latency_jitter": 0.005} latency + uniform(-0.005, 0.005) s
      {"fault": "fri_loss", "rate": 0.01}          measurement packets lost on the way
      {"push": [vx, vy]}      the ball's velocity in P changes by (vx, vy) m/s
      {"remove_ball": true}   the ball is taken off the plate
      {"place_ball": [x, y]}  a ball is put on the plate at (x, y) in P, at rest on it
      {"status": true}        time, ball, KRC state, counters, KRC cycle jitter
      {"stop": true}          end the run

Times in the schedule are seconds from the rig's start (``t0`` of the ready line).
"""

from __future__ import annotations

import json
import math
import os
import socket
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numba
import numpy as np

from ballbal.config import Experiment
from ballbal.config_schema import build
from ballbal.model import ball as ball_model
from ballbal.model.params import ModelParams
from ballbal.rig.camera_link import CameraLinkWriter, FrameFlag
from ballbal.rig.virtual_camera import VirtualCamera
from ballbal.robot import fri_protocol as fp
from ballbal.robot.krc_sim import KrcConfig, KrcSimulator, run_krc
from ballbal.vision.render import PLATE_HOME_WORLD, SceneLook, clutter_texture


@dataclass(frozen=True)
class VirtualRigSettings:
    """How the virtual rig runs and which faults it injects (SI; times from the rig's start).

    Attributes
    ----------
    cycle_time : FRI cycle, s.
    physics_rate_hz : ball integration rate (>= 1000).
    frame_rate_hz : camera rate.
    latency : capture -> delivery on the camera link, s (thesis: 0.060).
    latency_jitter : half-width of a uniform jitter added to the latency, s.
    dropout_rate : probability that one camera's image of a frame is lost.
    outlier_rate : probability that a frame shows the ball 5-15 cm from where it is.
    fri_loss_rate : probability that a measurement packet is lost on the way to the client.
    blackouts : (start, duration) s intervals without any frame.
    pushes : (time, dvx, dvy): at ``time`` the ball's velocity in P changes by (dvx, dvy) m/s.
    remove_ball_at : time the ball is taken off the plate, or None.
    place_ball_at : time the ball is put on the plate, or None: it lies there from the start.
    ball_start : (x_B, y_B) m in P where the ball is put (at rest on the plate).
    seed : seed of every random draw (noise, faults, scene clutter).
    """

    cycle_time: float = 0.002
    physics_rate_hz: float = 2000.0
    frame_rate_hz: float = 50.0
    latency: float = 0.060
    latency_jitter: float = 0.0
    dropout_rate: float = 0.0
    outlier_rate: float = 0.0
    fri_loss_rate: float = 0.0
    blackouts: tuple[tuple[float, float], ...] = ()
    pushes: tuple[tuple[float, float, float], ...] = ()
    remove_ball_at: float | None = None
    place_ball_at: float | None = None
    ball_start: tuple[float, float] = (0.0, 0.0)
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.001 <= self.cycle_time <= 0.1:
            raise ValueError(f"cycle_time: must be 0.001..0.1 s, got {self.cycle_time!r}")
        if not self.physics_rate_hz >= 1000:
            raise ValueError(f"physics_rate_hz: must be >= 1000, got {self.physics_rate_hz!r}")
        if not 1 <= self.frame_rate_hz <= 200:
            raise ValueError(f"frame_rate_hz: must be 1..200, got {self.frame_rate_hz!r}")
        if not 0 <= self.latency <= 1:
            raise ValueError(f"latency: must be 0..1 s, got {self.latency!r}")
        if not 0 <= self.latency_jitter <= self.latency:
            raise ValueError(f"latency_jitter: must be 0..latency, got {self.latency_jitter!r}")
        for name in ("dropout_rate", "outlier_rate", "fri_loss_rate"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name}: a probability in [0, 1], got {getattr(self, name)!r}")
        for start, duration in self.blackouts:
            if not (start >= 0 and duration > 0):
                raise ValueError(f"blackouts: (start >= 0, duration > 0) s, got {(start, duration)}")
        if any(push[0] < 0 for push in self.pushes):
            raise ValueError("pushes: times must be >= 0 s")
        for name in ("remove_ball_at", "place_ball_at"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ValueError(f"{name}: a time >= 0 s or null, got {value!r}")


def settings_from_mapping(data: Any, file: str = "<defaults>",
                          path: str = "rig.virtual") -> VirtualRigSettings:
    """Validated settings from a parsed mapping (an experiment's ``rig.virtual:`` section);
    a mistake is a ``ConfigError`` naming ``file`` and the key path."""
    return build(VirtualRigSettings, data, file, path)


def home_pose(params: ModelParams) -> tuple[float, ...]:
    """(5,) the KRC's home pose: the pivot below the plate surface at PLATE_HOME_WORLD, level."""
    x, y, z = PLATE_HOME_WORLD
    return (x, y, z - params.plate.pivot_depth, 0.0, 0.0)


def world_from_plate_surface(pose: np.ndarray, params: ModelParams) -> np.ndarray:
    """(4, 4) the plate's top surface (z = 0 of the rendered plate) for a pivot pose q (5,)."""
    out = np.eye(4)
    out[:3, :3] = ball_model.rotation(pose[3], pose[4])
    out[:3, 3] = pose[:3] + out[:3, :3] @ np.array([0.0, 0.0, params.plate.pivot_depth])
    return out


# --- the ball ----------------------------------------------------------------------------------

@numba.njit(cache=True, nogil=True)
def _roll(code, b, pl0, pl1, prm, n, dt):
    """RK4 of the ball state b (5,) over n steps of dt, the plate (15,) linear from pl0 to pl1."""
    k = np.empty((4, 5))
    x = np.empty(5)
    pl = np.empty(15)
    acc = np.empty(3)
    for s in range(n):
        for stage in range(4):
            c = 0.0 if stage == 0 else (0.5 if stage < 3 else 1.0)
            frac = (s + c) / n
            for i in range(15):
                pl[i] = pl0[i] + frac * (pl1[i] - pl0[i])
            for i in range(5):
                x[i] = b[i] + (c * dt * k[stage - 1, i] if stage > 0 else 0.0)
            ball_model.accelerations(code, x, pl, prm, acc)
            k[stage, 0], k[stage, 1] = x[2], x[3]
            k[stage, 2], k[stage, 3], k[stage, 4] = acc[0], acc[1], acc[2]
        for i in range(5):
            b[i] += dt / 6.0 * (k[0, i] + 2.0 * k[1, i] + 2.0 * k[2, i] + k[3, i])


class VirtualBall:
    """The ball on the KRC's plate (``physical`` model); None-able: placed, removed, fallen.

    Parameters
    ----------
    params : model parameters (the variant is forced to ``physical``).
    substeps : integration steps per KRC tick.
    """

    def __init__(self, params: ModelParams, substeps: int) -> None:
        self.params = ModelParams(ball=params.ball, plate=params.plate, variant="physical",
                                  robot_poles=params.robot_poles, gravity=params.gravity)
        self._code, self._prm = self.params.model_code, self.params.vector
        self.substeps = substeps
        self.state: np.ndarray | None = None  # (5,) [x_B, y_B, dx_B, dy_B, sigma]
        self.gone_reason = "not placed"
        still = np.zeros(15)  # load the compiled integrator now, not in the first KRC cycle
        _roll(self._code, np.zeros(5), still, still, self._prm, 1, 1e-3)

    def place(self, x: float, y: float, plate: np.ndarray) -> None:
        """Put the ball at (x, y) in P, at rest relative to the plate (plate (15,))."""
        w = ball_model.plate_angular_velocity(plate[3], plate[4], plate[8], plate[9])
        self.state = np.array([x, y, 0.0, 0.0, w[2]])

    def remove(self, reason: str) -> None:
        """The ball is gone (taken off, fell off)."""
        if self.state is not None:
            self.state, self.gone_reason = None, reason

    def push(self, dv: tuple[float, float]) -> None:
        """Change the ball's velocity in P by dv (2,) m/s."""
        if self.state is not None:
            self.state[2:4] += dv

    def step(self, plate0: np.ndarray, plate1: np.ndarray, dt: float) -> None:
        """Advance by dt while the plate state (15,) goes from plate0 to plate1."""
        if self.state is None:
            return
        _roll(self._code, self.state, plate0, plate1, self._prm, self.substeps,
              dt / self.substeps)
        half = self.params.plate.half_size
        if not (abs(self.state[0]) <= half and abs(self.state[1]) <= half):
            self.remove("fell off")
        elif not np.all(np.isfinite(self.state)):
            self.remove("non-finite state")

    def world_position(self, pose: np.ndarray) -> np.ndarray | None:
        """(3,) ball centre in W for the plate pose q (5,), or None."""
        if self.state is None:
            return None
        return ball_model.ball_world_position(self.state, pose, self.params)


# --- the rig -----------------------------------------------------------------------------------

def _percentiles(values) -> dict[str, float]:
    """p50, p99, max (NaN when empty) and count of some durations, s."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan, "n": 0}
    p50, p99 = np.percentile(values, [50, 99])
    return {"p50": float(p50), "p99": float(p99), "max": float(values.max()), "n": values.size}


def _raise_priority(realtime: int | None = None, nice: int | None = None) -> bool:
    """SCHED_FIFO ``realtime`` priority or a lower ``nice`` for the calling thread, if permitted."""
    try:
        if realtime is not None:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(realtime))
        if nice is not None:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), nice)
    except (OSError, AttributeError):
        return False
    return True


@dataclass(frozen=True)
class Snapshot:
    """Plate and ball at one KRC tick: time (s, monotonic), pose q (5,), rate (5,), ball (5,)."""

    time: float
    pose: np.ndarray
    rate: np.ndarray
    ball: np.ndarray | None


class _LossyTransport:
    """A transport whose sends are lost with a probability (FRI packet loss)."""

    def __init__(self, transport, faults: "_Faults") -> None:
        self._transport, self._faults = transport, faults
        self.lost = 0

    def recv(self, timeout):
        return self._transport.recv(timeout)

    def send(self, data) -> bool:
        if self._faults.draw(self._faults.fri_loss_rate):
            self.lost += 1
            return True
        return self._transport.send(data)

    @property
    def dropped_foreign(self) -> int:
        return self._transport.dropped_foreign


@dataclass
class _Faults:
    """The faults in force (mutable: the control socket changes them)."""

    rng: np.random.Generator
    dropout_rate: float = 0.0
    outlier_rate: float = 0.0
    fri_loss_rate: float = 0.0
    latency_jitter: float = 0.0
    blackouts: list[tuple[float, float]] = field(default_factory=list)
    events: list[tuple[float, str, Any]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def draw(self, rate: float) -> bool:
        """True with probability ``rate``."""
        if rate <= 0:
            return False
        with self.lock:
            return bool(self.rng.random() < rate)

    def in_blackout(self, t: float) -> bool:
        return any(start <= t < start + duration for start, duration in self.blackouts)


class VirtualRig:
    """The rig's parts and threads (see the module docstring); ``run()`` blocks until stopped.

    Parameters
    ----------
    experiment : ball, plate and robot poles come from it (the ball model is ``physical``).
    settings : rates, latency, faults.
    cameras : (left, right) cameras of the shipped virtual-rig calibration.
    transport : the KRC's UDP transport (bound; peer = the FRI client's address).
    link : the camera link to publish on.
    clock : monotonic clock, s.
    """

    def __init__(self, experiment: Experiment, settings: VirtualRigSettings, cameras,
                 transport, link: CameraLinkWriter, clock=time.monotonic) -> None:
        self.settings, self.link, self._clock = settings, link, clock
        seeds = np.random.SeedSequence(settings.seed).spawn(5)
        rngs = [np.random.default_rng(s) for s in seeds]
        params = experiment.model_params
        self.krc = KrcSimulator(KrcConfig(cycle_time=settings.cycle_time,
                                          home_pose=home_pose(params),
                                          poles=tuple(experiment.robot.poles)), rngs[0])
        substeps = max(1, math.ceil(settings.cycle_time * settings.physics_rate_hz - 1e-9))
        self.ball = VirtualBall(params, substeps)
        self.radius = params.ball.radius
        look = SceneLook()
        floor = clutter_texture(look, rngs[1])
        self.cameras = tuple(VirtualCamera(cam, look, floor, rng)
                             for cam, rng in zip(cameras, rngs[2:4]))
        self.faults = _Faults(rngs[4], settings.dropout_rate, settings.outlier_rate,
                              settings.fri_loss_rate, settings.latency_jitter,
                              list(settings.blackouts))
        self.faults.events = sorted(
            [(t, "push", (dvx, dvy)) for t, dvx, dvy in settings.pushes]
            + ([(settings.remove_ball_at, "remove", None)] if settings.remove_ball_at is not None
               else []))
        self.transport = _LossyTransport(transport, self.faults)
        self.stop_event = threading.Event()
        self.t0 = clock()  # reset when run() starts
        self._place_at = settings.place_ball_at if settings.place_ball_at is not None else 0.0
        self._plate_before = self._plate_vector()
        self.snapshot = Snapshot(self.t0, self._plate_before[:5].copy(),
                                 self._plate_before[5:10].copy(), None)
        self._ticks = deque(maxlen=1 << 16)
        self._render_times = deque(maxlen=1 << 12)
        self._pending: deque = deque()
        self._pending_ready = threading.Condition()
        self.counts = dict.fromkeys(("frames", "published", "dropped_images", "blackout_frames",
                                     "outliers", "late_publish", "skipped_frames"), 0)
        self.krc_counts: dict[str, int] = {}
        for camera in self.cameras:  # compile and warm the renderer before the clock starts
            camera.render(None, world_from_plate_surface(self.snapshot.pose, self.ball.params),
                          self.radius)

    def _plate_vector(self) -> np.ndarray:
        plate = self.krc.plate
        return np.concatenate([plate.pose, plate.rate, plate.accel])

    # ---- KRC thread ---------------------------------------------------------------------------
    def _on_tick(self, krc: KrcSimulator) -> None:
        now = self._clock()
        self._ticks.append(now)
        t = now - self.t0
        plate = self._plate_vector()
        self.ball.step(self._plate_before, plate, self.settings.cycle_time)
        self._plate_before = plate
        if self._place_at is not None and t >= self._place_at:
            self._place_at = None
            self.ball.place(*self.settings.ball_start, plate)
        events = self.faults.events
        while events and events[0][0] <= t:
            with self.faults.lock:
                _, kind, value = events.pop(0)
            if kind == "push":
                self.ball.push(value)
            elif kind == "remove":
                self.ball.remove("taken off")
            elif kind == "place":
                self.ball.place(value[0], value[1], plate)
        ball = None if self.ball.state is None else self.ball.state.copy()
        self.snapshot = Snapshot(now, plate[:5], plate[5:10], ball)

    def _run_krc(self) -> None:
        self.krc_counts = run_krc(self.krc, self.transport, math.inf, clock=self._clock,
                                  on_tick=self._on_tick, realtime_priority=True)

    def cycle_jitter(self) -> dict[str, float]:
        """KRC tick intervals vs the cycle: p50, p99 and max of |interval - cycle|, s."""
        ticks = np.array(self._ticks)
        return _percentiles(np.abs(np.diff(ticks) - self.settings.cycle_time) if len(ticks) > 1
                            else [])

    # ---- camera threads -----------------------------------------------------------------------
    def _render_frame(self, index: int, snap: Snapshot) -> tuple | None:
        """Render one frame from a snapshot; None when it never arrives (blackout, both lost)."""
        faults, params = self.faults, self.ball.params
        self.counts["frames"] += 1
        if faults.in_blackout(snap.time - self.t0):
            self.counts["blackout_frames"] += 1
            return None
        lost = [faults.draw(faults.dropout_rate) for _ in self.cameras]
        self.counts["dropped_images"] += sum(lost)
        if all(lost):
            return None
        flags = FrameFlag.NONE
        truth = None if snap.ball is None else ball_model.ball_world_position(snap.ball, snap.pose,
                                                                              params)
        shown = truth
        surface = world_from_plate_surface(snap.pose, params)
        if truth is None:
            flags |= FrameFlag.NO_BALL
        elif faults.draw(faults.outlier_rate):
            with faults.lock:
                angle, distance = faults.rng.uniform(0, 2 * np.pi), faults.rng.uniform(0.05, 0.15)
            shown = truth + surface[:3, :2] @ (distance * np.array([np.cos(angle), np.sin(angle)]))
            flags |= FrameFlag.OUTLIER
            self.counts["outliers"] += 1
        images = [None if miss else camera.render(shown, surface, self.radius)
                  for camera, miss in zip(self.cameras, lost)]
        with faults.lock:
            jitter = faults.rng.uniform(-1, 1) * faults.latency_jitter
        due = snap.time + self.settings.latency + jitter
        return due, (index, snap.time, images[0], images[1], flags, truth, snap.pose)

    def _camera_loop(self) -> None:
        _raise_priority(nice=-10)
        period = 1.0 / self.settings.frame_rate_hz
        index = 0
        while not self.stop_event.is_set():
            capture = self.t0 + index * period
            wait = capture - self._clock()
            if wait > 0 and self.stop_event.wait(wait):
                break
            if wait < -period:  # rendering fell behind: those frames were never taken
                skipped = int(-wait / period)
                self.counts["skipped_frames"] += skipped
                index += skipped
            started = time.perf_counter()
            frame = self._render_frame(index, self.snapshot)
            self._render_times.append(time.perf_counter() - started)
            index += 1
            if frame is not None:
                with self._pending_ready:
                    last = self._pending[-1][0] if self._pending else -math.inf
                    self._pending.append((max(frame[0], last), frame[1]))
                    self._pending_ready.notify()
        with self._pending_ready:
            self._pending_ready.notify()

    def _publish_loop(self) -> None:
        _raise_priority(realtime=10)  # short work, but on time: below the KRC's 20
        while not self.stop_event.is_set():
            with self._pending_ready:
                if not self._pending:
                    self._pending_ready.wait(0.1)
                    continue
                due, frame = self._pending[0]
            wait = due - self._clock()
            if wait > 0:
                time.sleep(min(wait, 0.05))
                continue
            with self._pending_ready:
                self._pending.popleft()
            self.link.publish(*frame)
            self.counts["published"] += 1
            if -wait > 0.002:
                self.counts["late_publish"] += 1

    # ---- control --------------------------------------------------------------------------------
    def command(self, message: dict[str, Any]) -> dict[str, Any]:
        """Apply one control message (see the module docstring); returns the answer."""
        t = self._clock() - self.t0
        faults = self.faults
        if message.get("stop"):
            self.stop_event.set()
            return {"ok": True}
        if message.get("status"):
            return {"ok": True, **self.status()}
        if "push" in message:
            dvx, dvy = (float(v) for v in message["push"])
            with faults.lock:
                faults.events.insert(0, (t, "push", (dvx, dvy)))
            return {"ok": True, "t": t}
        if message.get("remove_ball"):
            with faults.lock:
                faults.events.insert(0, (t, "remove", None))
            return {"ok": True, "t": t}
        if "place_ball" in message:
            x, y = (float(v) for v in message["place_ball"])
            with faults.lock:
                faults.events.insert(0, (t, "place", (x, y)))
            return {"ok": True, "t": t}
        kind = message.get("fault")
        if kind == "blackout":
            duration = float(message.get("duration", 0.3))
            start = t + float(message.get("delay", 0.0))
            faults.blackouts.append((start, duration))
            return {"ok": True, "start": start, "duration": duration}
        rates = {"dropout": "dropout_rate", "outlier": "outlier_rate", "fri_loss": "fri_loss_rate"}
        if kind in rates:
            rate = float(message.get("rate", 0.0))
            if not 0 <= rate <= 1:
                return {"ok": False, "error": f"rate: a probability in [0, 1], got {rate}"}
            setattr(faults, rates[kind], rate)
            return {"ok": True, "t": t}
        if kind == "jitter":
            faults.latency_jitter = min(max(float(message.get("latency_jitter", 0.0)), 0.0),
                                        self.settings.latency)
            return {"ok": True, "t": t}
        return {"ok": False, "error": f"unknown command {json.dumps(message)[:80]}; see "
                                      "ballbal.rig.virtual for the commands"}

    def status(self) -> dict[str, Any]:
        """Time, ball, KRC state and counters, KRC cycle jitter (JSON-ready)."""
        snap = self.snapshot
        return {
            "t": self._clock() - self.t0,
            "ball": None if snap.ball is None else snap.ball.tolist(),
            "ball_gone": self.ball.gone_reason if snap.ball is None else None,
            "plate_pose": snap.pose.tolist(),
            "krc_state": fp.FriState(self.krc.state).name,
            "krc_quality": fp.FriQuality(self.krc.quality).name,
            "krc_faults": [f.name for _, f in self.krc.faults],
            "krc_counts": dict(self.krc.counts), "fri_lost": self.transport.lost,
            "camera_counts": dict(self.counts), "cycle_jitter": self.cycle_jitter(),
            "render_time": _percentiles(self._render_times),
        }

    def _control_loop(self, sock: socket.socket) -> None:
        sock.settimeout(0.1)
        while not self.stop_event.is_set():
            try:
                data, address = sock.recvfrom(65536)
            except (TimeoutError, socket.timeout):
                continue
            except OSError:
                return
            answers = []
            for line in data.decode("utf-8", "replace").splitlines():
                if not line.strip():
                    continue
                try:
                    message = json.loads(line)
                    if not isinstance(message, dict):
                        raise ValueError("a command is a JSON object")
                    answers.append(self.command(message))
                except (ValueError, TypeError) as error:
                    answers.append({"ok": False, "error": str(error)})
            sock.sendto(("\n".join(json.dumps(a) for a in answers) + "\n").encode(), address)

    # ---- lifetime -------------------------------------------------------------------------------
    def run(self, duration: float, control: socket.socket | None = None,
            parent_pid: int | None = None, on_ready=None) -> dict[str, Any]:
        """Run the threads until ``stop``, ``duration`` s, or the death of the process
        ``parent_pid`` (checked as a change of this process' parent); ``on_ready(rig)`` is
        called once the rig's clock starts (``t0``), before the threads do."""
        # a thread holding the GIL in Python code must not keep the KRC waiting for the default
        # 5 ms switch interval (rendering itself runs without the GIL)
        sys.setswitchinterval(2e-4)
        self.t0 = self._clock()
        self.snapshot = Snapshot(self.t0, self.snapshot.pose, self.snapshot.rate, None)
        if on_ready is not None:
            on_ready(self)
        threads = [threading.Thread(target=self._run_krc, name="krc", daemon=True),
                   threading.Thread(target=self._camera_loop, name="camera", daemon=True),
                   threading.Thread(target=self._publish_loop, name="publish", daemon=True)]
        if control is not None:
            threads.append(threading.Thread(target=self._control_loop, args=(control,),
                                            name="control", daemon=True))
        for thread in threads:
            thread.start()
        reason = "stopped"
        while not self.stop_event.wait(0.05):
            if self._clock() - self.t0 >= duration:
                reason = "duration"
                break
            if parent_pid is not None and os.getppid() != parent_pid:
                reason = "parent died"
                break
            if not threads[0].is_alive():
                reason = "krc ended"
                break
        self.stop_event.set()
        self.krc.close()
        for thread in threads:
            thread.join(timeout=2.0)
        return {"reason": reason, **self.status()}
