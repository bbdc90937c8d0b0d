"""The virtual rig: simulated KRC + ball physics + two virtual cameras, apart from the loop.

What runs (``ballbal virtual-rig``, or :func:`ballbal.rig.virtual.process.start_virtual_rig`):

* **KRC** (thread ``krc``, SCHED_FIFO when permitted): :class:`~ballbal.robot.krc_sim.KrcSimulator`
  paced by :func:`~ballbal.robot.krc_runner.run_krc` on UDP 127.0.0.1, every FRI cycle. Its
  Cartesian pose q is the plate's pivot in W; at home the top surface's centre is at
  :data:`~ballbal.vision.render.PLATE_HOME_WORLD`, level.
* **Ball** (:mod:`~ballbal.rig.virtual.ball`, in the KRC thread, after every tick): the ``physical``
  model of the experiment's ball and plate, integrated by RK4 at ``physics_rate_hz`` (>= 1 kHz) from
  the plate's actual pose, rate and acceleration (linear between two ticks). The ball state is in the plate frame P,
  relative to the plate the KRC moves. Off the plate (|x_B| or |y_B| > half size) it is gone.
* **Cameras** (:mod:`~ballbal.rig.virtual.cameras`, a child process, so that rendering never holds
  the KRC's interpreter lock): after every tick the KRC thread writes the plate pose and the ball's
  position on it into a shared snapshot block; at ``frame_rate_hz`` the camera process renders the newest into
  two Bayer frames with the shipped virtual-rig calibration (:mod:`~ballbal.rig.virtual.render`) and
  puts them on the camera link (:mod:`~ballbal.rig.virtual.camera_link`) at capture time +
  ``latency`` (+ jitter).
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
                              ([x, y, vx, vy]: rolling at (vx, vy) m/s relative to it)
      {"scenario": "start"}   the ball's events count from now (``hold_scenario``)
      {"status": true}        time, ball, KRC state, counters, KRC cycle jitter and lateness
      {"stop": true}          end the run

Times in the schedule are seconds from the rig's start (``t0`` of the ready line); the ball's
events (the disturbances, ``remove_ball_at``) count from the scenario's start, which is the
rig's start too unless ``hold_scenario`` holds them until a ``{"scenario": "start"}`` message
(``ballbal run`` sends it when its loop is ready, so that a loop that took seconds to load its
compiled code still meets the first push at its time). A ball command sent before then acts
at the start.

The ball and what happens to it come from the experiment, as in ``simulate``: the true plant
(``Experiment.plant_params``: the ball of ``disturbances.mismatch``, its added force, damping
and rolling resistance; the KRC's inner loop has the true robot poles) and the events of
``disturbances`` (pushes; placements -- without one, the ball is put at rest at the centre at
the start). The cameras keep the experiment's time too, unless set apart
(:meth:`VirtualRigSettings.following`): a frame every controller period (``controller.rate_hz``),
delivered ``delay.ball_frames`` periods after its capture, and as many more as the vision delay's
mismatch says (``disturbances.mismatch.ball_delay_frames``).

**Lockstep** (``lockstep``, :mod:`ballbal.rig.virtual.lockstep`): the same rig on a virtual clock.
The KRC thread runs :func:`~ballbal.robot.krc_runner.run_krc_lockstep` instead of ``run_krc``;
before each tick the cameras (:class:`~ballbal.rig.virtual.cameras.LockstepCameras`, in this
process) render and publish what is due and wait for the loop's step. Control messages act at the
tick the rig is at (it waits for the loop, so a message the loop's side sends between two of its
steps acts at the frame it stepped on); the schedule's times are virtual.
"""

from __future__ import annotations

import bisect
import json
import math
import os
import socket
import sys
import threading
import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ballbal.config import Experiment
from ballbal.config_schema import build
from ballbal.disturbances import Disturbances, Push
from ballbal.errors import ConfigError
from ballbal.model import ball as ball_model
from ballbal.model.params import ModelParams
from ballbal.rig.runtime import priority
from ballbal.rig.virtual.ball import VirtualBall
from ballbal.rig.virtual.cameras import CameraSnapshot, SnapshotBlock, percentiles
from ballbal.robot import fri_protocol as fp
from ballbal.robot.krc_runner import run_krc, run_krc_lockstep
from ballbal.robot.krc_sim import KrcConfig, KrcSimulator
from ballbal.robot.realtime import request_priority
from ballbal.vision.render import PLATE_HOME_WORLD


@dataclass(frozen=True)
class VirtualRigSettings:
    """How the virtual rig runs and which faults it injects (SI; times from the rig's start).

    Attributes
    ----------
    cycle_time : FRI cycle, s.
    physics_rate_hz : ball integration rate (>= 1000).
    frame_rate_hz : camera rate; None: the experiment's ``controller.rate_hz``.
    latency : capture -> delivery on the camera link, s; None: the experiment's true vision
        delay, ``delay.ball_frames`` + ``disturbances.mismatch.ball_delay_frames`` controller
        periods (thesis: 3 frames, 0.060 s). A latency set apart is the true one.
    latency_jitter : half-width of a uniform jitter added to the latency, s.
    dropout_rate : probability that one camera's image of a frame is lost.
    outlier_rate : probability that a frame shows the ball 5-15 cm from where it is.
    ball_noise_std : std (m) of a displacement, per plate axis and frame, of the ball the
        cameras are shown (the rig's truth stays the true ball): the measurement noise of
        ``simulate`` (``noise.ball_std``) on the virtual rig, whose rendered cameras alone see
        the ball to a fraction of a millimetre. 0 (default): the cameras' own noise only.
    fri_loss_rate : probability that a measurement packet is lost on the way to the client.
    blackouts : (start, duration) s intervals without any frame.
    remove_ball_at : time the ball is taken off the plate, or None.
    seed : seed of every random draw (noise, faults, scene clutter).
    hold_scenario : the ball's events wait for a ``{"scenario": "start"}`` message (the
        module docstring).

    The ball's pushes and placements are the experiment's ``disturbances``.
    """

    cycle_time: float = 0.002
    physics_rate_hz: float = 2000.0
    frame_rate_hz: float | None = None
    latency: float | None = None
    latency_jitter: float = 0.0
    dropout_rate: float = 0.0
    outlier_rate: float = 0.0
    ball_noise_std: float = 0.0
    fri_loss_rate: float = 0.0
    blackouts: tuple[tuple[float, float], ...] = ()
    remove_ball_at: float | None = None
    seed: int = 0
    hold_scenario: bool = False

    def __post_init__(self) -> None:
        if not 0.001 <= self.cycle_time <= 0.1:
            raise ValueError(f"cycle_time: must be 0.001..0.1 s, got {self.cycle_time!r}")
        if not self.physics_rate_hz >= 1000:
            raise ValueError(f"physics_rate_hz: must be >= 1000, got {self.physics_rate_hz!r}")
        if self.frame_rate_hz is not None and not 1 <= self.frame_rate_hz <= 200:
            raise ValueError(f"frame_rate_hz: must be 1..200, got {self.frame_rate_hz!r}")
        if self.latency is not None and not 0 <= self.latency <= 1:
            raise ValueError(f"latency: must be 0..1 s, got {self.latency!r}")
        if not 0 <= self.latency_jitter <= (1.0 if self.latency is None else self.latency):
            raise ValueError(f"latency_jitter: must be 0..latency, got {self.latency_jitter!r}")
        if not 0 <= self.ball_noise_std <= 0.1:
            raise ValueError(f"ball_noise_std: must be 0..0.1 m, got {self.ball_noise_std!r}")
        for name in ("dropout_rate", "outlier_rate", "fri_loss_rate"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"{name}: a probability in [0, 1], got {getattr(self, name)!r}")
        for start, duration in self.blackouts:
            if not (start >= 0 and duration > 0):
                raise ValueError(f"blackouts: (start >= 0, duration > 0) s, got {(start, duration)}")
        value = self.remove_ball_at
        if value is not None and not (math.isfinite(value) and value >= 0):
            raise ValueError(f"remove_ball_at: a time >= 0 s or null, got {value!r}")

    def following(self, experiment: Experiment) -> VirtualRigSettings:
        """These settings with the cameras' rate and latency the experiment's where they are
        None (the attributes); the same settings when both are set. The one place the virtual
        rig takes its camera timing from an experiment: ``ballbal run`` journals what it gives,
        the rig's process runs on it. A derived timing out of range is a ``ConfigError``."""
        rate_hz = experiment.controller.rate_hz
        rate = rate_hz if self.frame_rate_hz is None else self.frame_rate_hz
        latency, jitter = self.latency, self.latency_jitter
        if latency is None:
            frames = (experiment.delay.ball_frames  # (>= 0: the experiment checks it)
                      + experiment.disturbances.mismatch.ball_delay_frames)
            latency = frames / rate_hz
            jitter = min(jitter, latency)
        try:
            return replace(self, frame_rate_hz=rate, latency=latency, latency_jitter=jitter)
        except ValueError as error:
            raise ConfigError(experiment.source, "rig.virtual",
                              f"{error} (derived from controller.rate_hz and delay.ball_frames; "
                              "give rig.virtual.frame_rate_hz or latency)") from None


def settings_from_mapping(data: Any, file: str = "<defaults>",
                          path: str = "rig.virtual") -> VirtualRigSettings:
    """Validated settings from a parsed mapping (an experiment's ``rig.virtual:`` section);
    a mistake is a ``ConfigError`` naming ``file`` and the key path."""
    return build(VirtualRigSettings, data, file, path)


def ball_events(disturbances: Disturbances, remove_at: float | None
                ) -> list[tuple[float, str, Any]]:
    """The rig's ball events in time order: (time s, ``push`` | ``place`` | ``remove``, value),
    a push's value (dvx, dvy), a placement's (x, y, vx, vy); without a placement in the
    disturbances, the ball is put at rest at the centre at 0 s."""
    events: list[tuple[float, str, Any]] = []
    for event in disturbances.events:
        if isinstance(event, Push):
            events.append((event.time, "push", tuple(event.dv)))
        else:
            events.append((event.time, "place", (*event.position, *event.velocity)))
    if not disturbances.placements:
        events.insert(0, (0.0, "place", (0.0, 0.0, 0.0, 0.0)))
    if remove_at is not None:
        events.append((remove_at, "remove", None))
    return sorted(events, key=lambda event: event[0])


def home_pose(params: ModelParams) -> tuple[float, ...]:
    """(5,) the KRC's home pose: the pivot below the plate surface at PLATE_HOME_WORLD, level."""
    x, y, z = PLATE_HOME_WORLD
    return (x, y, z - params.plate.pivot_depth, 0.0, 0.0)


# --- the rig -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Snapshot:
    """Plate and ball at one KRC tick: time (s, monotonic), pose q (5,), rate (5,), ball (5,)."""

    time: float
    pose: np.ndarray
    rate: np.ndarray
    ball: np.ndarray | None


class _LossyTransport:
    """A transport whose sends are lost with a probability (FRI packet loss); ``send`` is
    False for a lost one (a lockstep KRC waits for no answer to it)."""

    def __init__(self, transport, rng: np.random.Generator, rate: float) -> None:
        self._transport, self._rng, self.rate = transport, rng, rate
        self.lost = 0

    def recv(self, timeout):
        return self._transport.recv(timeout)

    def send(self, data) -> bool:
        if self.rate > 0 and self._rng.random() < self.rate:
            self.lost += 1
            return False
        return self._transport.send(data)

    @property
    def dropped_foreign(self) -> int:
        return self._transport.dropped_foreign


class VirtualRig:
    """The KRC, the ball and the control of the rig; the cameras run in
    :class:`~ballbal.rig.virtual.camera_process.CameraProcess`.

    ``run()`` blocks until stopped.

    Parameters
    ----------
    experiment : ball, plate and robot poles come from it (the ball model is ``physical``).
    settings : rates, latency, faults.
    transport : the KRC's UDP transport (bound; peer = the FRI client's address).
    cameras : factory ``cameras(snapshot_block_name)`` of the camera side (a
        :class:`~ballbal.rig.virtual.camera_process.CameraProcess`, or anything with
        ``command(dict) -> dict`` and ``stop()``; in lockstep a
        :class:`~ballbal.rig.virtual.cameras.LockstepCameras`).
    clock : monotonic clock, s.
    lockstep : the :class:`~ballbal.rig.virtual.lockstep.LockstepClock` to run on (then
        ``clock`` is its time), or None: real time.
    stop_event : the Event that stops the rig (None: a new one; given, the lockstep cameras
        can share it).
    """

    def __init__(self, experiment: Experiment, settings: VirtualRigSettings, transport,
                 cameras, clock=time.monotonic, lockstep=None,
                 stop_event: threading.Event | None = None) -> None:
        self.lockstep = lockstep
        clock = lockstep.now if lockstep is not None else clock
        self.settings, self._clock = settings, clock
        seeds = np.random.SeedSequence(settings.seed).spawn(6)
        params = experiment.plant_params  # the true ball and robot
        self.krc = KrcSimulator(KrcConfig(cycle_time=settings.cycle_time,
                                          home_pose=home_pose(params),
                                          poles=params.robot_poles),
                                np.random.default_rng(seeds[0]))
        substeps = max(1, math.ceil(settings.cycle_time * settings.physics_rate_hz - 1e-9))
        self.ball = VirtualBall(params, substeps)
        self.transport = _LossyTransport(transport, np.random.default_rng(seeds[5]),
                                         settings.fri_loss_rate)
        self._lock = threading.Lock()
        self.events = ball_events(experiment.disturbances, settings.remove_ball_at)
        #: rig time (s) at which the scenario's (the ball events') time is 0; None: held
        self.scenario_start: float | None = None if settings.hold_scenario else 0.0
        self.stop_event = threading.Event() if stop_event is None else stop_event
        self.t0 = clock()  # reset when run() starts
        self._plate_before = self._plate_vector()
        self.snapshot = Snapshot(self.t0, self._plate_before[:5].copy(),
                                 self._plate_before[5:10].copy(), None)
        # the KRC's tick times, a ring the status reads with one copy (a deque turned into an
        # array item by item held the interpreter lock, and so the KRC, for 30 ms)
        self._ticks = np.zeros(1 << 16)
        self._n_ticks = 0
        self.krc_counts: dict[str, int] = {}
        self.krc_timing: dict[str, int] = {}  # the KRC's own lateness, see run_krc
        self.krc_late_at: list[tuple[float, float]] = []  # (time, lateness) of its late ticks
        self.priority: str | None = None  # what run()'s thread got
        ball_params = self.ball.params  # (the block is read in the camera process; here in tests)
        self.block = SnapshotBlock(world_position=lambda xy, pose: ball_model.ball_world_position(
            xy, pose, ball_params))
        try:
            self.cameras = cameras(self.block.name)
        except BaseException:
            self.block.close()
            raise

    def _plate_vector(self) -> np.ndarray:
        return self.krc.plate_vector

    # ---- KRC thread ---------------------------------------------------------------------------
    def _on_tick(self, krc: KrcSimulator) -> None:
        now = self._clock()
        self._ticks[self._n_ticks % len(self._ticks)] = now
        self._n_ticks += 1
        t = now - self.t0
        plate = self._plate_vector()
        self.ball.step(self._plate_before, plate, self.settings.cycle_time)
        self._plate_before = plate
        started = self.scenario_start
        while started is not None and self.events and self.events[0][0] <= t - started:
            with self._lock:
                _, kind, value = self.events.pop(0)
            if kind == "push":
                self.ball.push(value)
            elif kind == "remove":
                self.ball.remove("taken off")
            elif kind == "place":
                self.ball.place(value[0], value[1], plate, value[2:4])
        ball = None if self.ball.state is None else self.ball.state.copy()
        self.snapshot = Snapshot(now, plate[:5], plate[5:10], ball)
        self.block.write(now, plate[:5], None if ball is None else ball[:2])

    def _frames(self, t: float) -> None:
        """Lockstep: the cameras' work before the tick at ``t`` (the scene of the last tick)."""
        self.cameras.tick(t, self._scene)

    def _scene(self) -> CameraSnapshot:
        """The cameras' view of the newest snapshot (the ball's centre in W)."""
        snap = self.snapshot
        world = None if snap.ball is None else ball_model.ball_world_position(
            snap.ball[:2], snap.pose, self.ball.params)
        return CameraSnapshot(snap.time, snap.pose, world)

    def _run_krc(self) -> None:
        if self.lockstep is not None:
            from ballbal.rig.virtual.lockstep import ANSWER_TIMEOUT

            if self.cameras.wait_for_reader():
                self.krc_counts = run_krc_lockstep(
                    self.krc, self.transport, self.lockstep.set, self.stop_event.is_set,
                    ANSWER_TIMEOUT, before_tick=self._frames, on_tick=self._on_tick,
                    timing=self.krc_timing)
            return
        self.krc_counts = run_krc(self.krc, self.transport, math.inf, clock=self._clock,
                                  on_tick=self._on_tick, realtime_priority=True,
                                  timing=self.krc_timing, late_at=self.krc_late_at)

    def cycle_jitter(self) -> dict[str, float]:
        """KRC tick intervals vs the cycle: p50, p99 and max of |interval - cycle|, s."""
        n, size = self._n_ticks, len(self._ticks)
        ticks = self._ticks[:n].copy() if n <= size else np.roll(self._ticks, -(n % size))
        return percentiles(np.abs(np.diff(ticks) - self.settings.cycle_time) if len(ticks) > 1
                           else [])

    # ---- control --------------------------------------------------------------------------------
    def command(self, message: dict[str, Any]) -> dict[str, Any]:
        """Apply one control message (see the module docstring); returns the answer."""
        t = self._clock() - self.t0
        if message.get("stop"):
            self.stop_event.set()
            return {"ok": True}
        if message.get("status"):
            return {"ok": True, **self.status()}
        if message.get("scenario") is not None:
            if message["scenario"] != "start":
                return {"ok": False, "error": f"scenario: only 'start', got "
                                              f"{message['scenario']!r}"}
            if self.scenario_start is None:
                self.scenario_start = t
            return {"ok": True, "t": t, "scenario_start": self.scenario_start}
        ball_events = {"push": "push", "remove_ball": "remove", "place_ball": "place"}
        for key, kind in ball_events.items():
            if message.get(key) is not None and message.get(key) is not False:
                value = None if kind == "remove" else tuple(float(v) for v in message[key])
                sizes = (4, 2) if kind == "place" else (2,)
                if value is not None and len(value) not in sizes:
                    return {"ok": False, "error": f"{key}: {' or '.join(map(str, sizes))} "
                                                  f"numbers, got {message[key]!r}"}
                if kind == "place" and len(value) == 2:
                    value = (*value, 0.0, 0.0)
                at = 0.0 if self.scenario_start is None else t - self.scenario_start
                with self._lock:  # after every event due by now: commands act in order
                    bisect.insort(self.events, (at, kind, value), key=lambda event: event[0])
                return {"ok": True, "t": t}
        if message.get("fault") == "fri_loss":
            rate = float(message.get("rate", 0.0))
            if not 0 <= rate <= 1:
                return {"ok": False, "error": f"rate: a probability in [0, 1], got {rate}"}
            self.transport.rate = rate
            return {"ok": True, "t": t}
        return self.cameras.command(message)

    def status(self) -> dict[str, Any]:
        """Time, ball, KRC state and counters, KRC cycle jitter, cameras (JSON-ready)."""
        snap = self.snapshot
        cameras = self.cameras.command({"status": True})
        return {
            "t": self._clock() - self.t0,
            "ball": None if snap.ball is None else snap.ball.tolist(),
            "ball_gone": self.ball.gone_reason if snap.ball is None else None,
            "plate_pose": snap.pose.tolist(),
            "krc_state": fp.FriState(self.krc.state).name,
            "krc_quality": fp.FriQuality(self.krc.quality).name,
            "krc_faults": [f.name for _, f in self.krc.faults],
            "krc_counts": dict(self.krc.counts), "krc_timing": dict(self.krc_timing),
            "krc_late_at": list(self.krc_late_at),
            "fri_lost": self.transport.lost,
            "camera_counts": cameras.get("camera_counts"), "cycle_jitter": self.cycle_jitter(),
            "render_time": cameras.get("render_time"),
            "camera_priorities": cameras.get("camera_priorities"),
            "rig_priority": self.priority,
        }

    def _control_loop(self, sock: socket.socket) -> None:
        request_priority(None, realtime=priority.RIG_SERVICE)  # shares the KRC's lock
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
        """Run until ``stop``, ``duration`` s, or the death of the process ``parent_pid``
        (checked as a change of this process' parent); ``on_ready(rig)`` is called once the
        rig's clock starts (``t0``), before the threads do. Stops the cameras at the end."""
        sys.setswitchinterval(2e-4)  # the control thread must not hold up the KRC for 5 ms
        # this thread shares the KRC thread's interpreter lock (rig/runtime/priority.py)
        self.priority = request_priority("virtual rig", realtime=priority.RIG_SERVICE)
        self.t0 = self._clock()
        self.snapshot = Snapshot(self.t0, self.snapshot.pose, self.snapshot.rate, None)
        self.cameras.command({"start": self.t0})
        if on_ready is not None:
            on_ready(self)
        threads = [threading.Thread(target=self._run_krc, name="krc", daemon=True)]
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
        result = {"reason": reason, **self.status()}
        self.close()
        return result

    def close(self) -> None:
        """Stop the cameras and remove the snapshot block."""
        self.cameras.stop()
        self.block.close()
