"""The virtual rig's cameras, in a process of their own next to the simulated KRC.

Rendering two frames every 20 ms is Python and compiled code; in the KRC's process it would
share the interpreter lock with the FRI cycle, and a rendering thread preempted while holding
the lock delays the KRC by milliseconds. So the rig's process starts this one
(:class:`~ballbal.rig.virtual.camera_process.CameraProcess`) and the two meet in a small
shared-memory block (:class:`SnapshotBlock`): the KRC thread writes the plate pose and the ball's
position on the plate after every tick (seqlock, as the camera link), the camera process reads the
newest at each capture and works out the ball's centre in W from them (the model's geometry, at
50 Hz instead of in every 2 ms KRC cycle).

:class:`CameraRig` is the camera side proper, usable in-process for tests: at ``frame_rate_hz``
it renders a snapshot into two Bayer frames (:class:`~ballbal.rig.virtual.render.VirtualCamera`),
applies the camera faults (blackouts, dropouts, outliers, latency jitter) and a publishing
thread puts each frame on the camera link at capture time + latency. The scene is taken at
each trigger and drawn a little later (:func:`render_delay`), between the loop's steps.
Commands are JSON objects over UDP 127.0.0.1 (forwarded by the rig's control socket):
``{"start": t0}``,
``{"fault": ...}``, ``{"status": true}``, ``{"stop": true}``.

:class:`LockstepCameras` is the camera side of a lockstep rig (:mod:`ballbal.rig.virtual.lockstep`):
the same :class:`CameraRig` in the rig's own process, driven by the KRC's ticks on the virtual
clock instead of threads on the wall clock: a frame taken at each trigger, published at its
time, and the rig held until the loop has stepped on it. What a frame shows (faults, outliers,
noise) is drawn in the KRC's thread at the trigger, so it follows the virtual clock and the
control messages in order; only the drawing of its images goes to one worker thread (in
order: the cameras' noise), which renders while the loop steps on the frames before (the
latency, three frames, is the time it has).
"""

from __future__ import annotations

import json
import math
import struct
import threading
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from multiprocessing import shared_memory
from typing import Any

import numpy as np

from ballbal.rig.runtime import priority
from ballbal.rig.virtual.camera_link import CameraLinkWriter, FrameFlag, attach_shared_memory
from ballbal.rig.virtual.render import VirtualCamera
from ballbal.robot.limits import frame_from_pose
from ballbal.robot.realtime import request_priority
from ballbal.vision.geometry import transform_points
from ballbal.vision.render import SceneLook, clutter_texture

LOOPBACK = "127.0.0.1"
#: s: a frame whose trigger time passed by more than this while the previous one rendered is lost.
_CAPTURE_TOLERANCE = 0.003
_SNAP = struct.Struct("<Qd5d2d")  # seq, time, pose q (5), ball (x_B, y_B) in P (NaN: no ball)


def surface_frame(pose: np.ndarray, pivot_depth: float) -> np.ndarray:
    """(4, 4) the plate's top surface (z = 0 of the rendered plate) for a pivot pose q (5,)."""
    out = np.eye(4)
    out[:3] = frame_from_pose(np.asarray(pose, dtype=float))
    out[:3, 3] += out[:3, 2] * pivot_depth
    return out


@dataclass(frozen=True)
class CameraSettings:
    """The camera side of :class:`~ballbal.rig.virtual.rig.VirtualRigSettings` (same fields, same
    meaning), so that the camera process need not import the experiment machinery. The rate
    and the latency are the rig's, taken from the experiment already
    (:meth:`~ballbal.rig.virtual.rig.VirtualRigSettings.following`): no defaults here."""

    frame_rate_hz: float
    latency: float
    latency_jitter: float = 0.0
    dropout_rate: float = 0.0
    outlier_rate: float = 0.0
    ball_noise_std: float = 0.0
    blackouts: tuple[tuple[float, float], ...] = ()
    seed: int = 0

    @classmethod
    def from_mapping(cls, data: dict[str, Any]) -> CameraSettings:
        """The camera fields of a (validated) rig settings mapping; other keys are ignored."""
        kwargs = {k: data[k] for k in cls.__dataclass_fields__ if k in data}
        kwargs["blackouts"] = tuple(tuple(b) for b in kwargs.get("blackouts", ()))
        return cls(**kwargs)


@dataclass(frozen=True)
class CameraSnapshot:
    """Plate and ball at one KRC tick: time (s, monotonic), pose q (5,), ball centre (3,) or None."""

    time: float
    pose: np.ndarray
    ball_world: np.ndarray | None


class SnapshotBlock:
    """The newest plate pose and ball position, shared between the KRC and the camera process.

    Parameters
    ----------
    name : the block to attach to (the reader's side); None creates one (the writer's side).
    world_position : the reader's ``world_position(ball_xy (2,), pose (5,)) -> (3,)``, the
        ball's centre in W for its position (x_B, y_B) in P on the plate at pose q
        (:func:`ballbal.model.ball.ball_world_position`); needed by :meth:`read` only.
    """

    def __init__(self, name: str | None = None, world_position=None) -> None:
        self._owner = name is None
        self._shm = (shared_memory.SharedMemory(create=True, size=_SNAP.size) if name is None
                     else attach_shared_memory(name))
        self.name = self._shm.name
        self._seq = 0
        self._world_position = world_position

    def write(self, t: float, pose: np.ndarray, ball_xy: np.ndarray | None) -> None:
        """Publish one snapshot: time (s), pose q (5,), the ball's (x_B, y_B) in P or None
        (the writer is one thread)."""
        buf, self._seq = self._shm.buf, self._seq + 1
        struct.pack_into("<Q", buf, 0, 2 * self._seq + 1)
        ball = (math.nan,) * 2 if ball_xy is None else (float(ball_xy[0]), float(ball_xy[1]))
        _SNAP.pack_into(buf, 0, 2 * self._seq + 1, t, *pose, *ball)
        struct.pack_into("<Q", buf, 0, 2 * self._seq + 2)

    def read(self) -> CameraSnapshot | None:
        """The newest snapshot, or None before the first (retries a torn read)."""
        while True:
            seq, t, *values = _SNAP.unpack_from(self._shm.buf, 0)
            if seq == 0:
                return None
            if seq % 2 == 0 and struct.unpack_from("<Q", self._shm.buf, 0)[0] == seq:
                pose, ball = np.array(values[:5]), np.array(values[5:])
                return CameraSnapshot(t, pose, None if np.isnan(ball).any()
                                      else self._world_position(ball, pose))

    def close(self) -> None:
        """Detach; the creator also removes the block."""
        self._shm.close()
        if self._owner:
            self._shm.unlink()


@dataclass
class CameraFaults:
    """The camera faults in force (the control socket changes them); times from t0, s."""

    rng: np.random.Generator
    dropout_rate: float = 0.0
    outlier_rate: float = 0.0
    latency_jitter: float = 0.0
    blackouts: list[tuple[float, float]] = field(default_factory=list)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def draw(self, rate: float) -> bool:
        """True with probability ``rate``."""
        if rate <= 0:
            return False
        with self.lock:
            return bool(self.rng.random() < rate)

    def uniform(self, low: float, high: float) -> float:
        with self.lock:
            return float(self.rng.uniform(low, high))

    def in_blackout(self, t: float) -> bool:
        return any(start <= t < start + duration for start, duration in self.blackouts)


def render_delay(latency: float, period: float) -> float:
    """s from a frame's trigger to its rendering: a quarter period after the publication
    instants (trigger + latency, on the same grid), so that the renderer's few ms of CPU fall
    between the loop's steps instead of on them (with a 60 ms latency at 50 Hz every frame is
    published as a later one is triggered: rendered at once, the two coincide on a 2-core host).
    The frame is the scene at the trigger all the same. 0 when the latency is below a period."""
    if latency < period:
        return 0.0
    return (latency + 0.25 * period) % period


def percentiles(values) -> dict[str, float]:
    """p50, p99, max (NaN when empty) and count of some durations, s (a sequence, or a deque:
    read with ``fromiter``, since ``np.asarray`` indexes a deque item by item, ms for
    thousands, holding the interpreter lock the real-time threads of the process need)."""
    values = (np.fromiter(values, float, len(values)) if isinstance(values, deque)
              else np.asarray(values, dtype=float))
    if values.size == 0:
        return {"p50": math.nan, "p99": math.nan, "max": math.nan, "n": 0}
    p50, p99 = np.percentile(values, [50, 99])
    return {"p50": float(p50), "p99": float(p99), "max": float(values.max()), "n": values.size}


class CameraRig:
    """Two virtual cameras with faults, publishing on a camera link (see the module docstring).

    Parameters
    ----------
    settings : :class:`CameraSettings` or the rig's settings (rates, latency, faults, seed).
    cameras : (left, right) cameras.
    radius_m, pivot_depth : the ball's radius and the plate's pivot depth, m.
    link : where frames go.
    snapshots : callable returning the newest :class:`CameraSnapshot` (or None).
    clock : monotonic clock, s.
    """

    def __init__(self, settings, cameras, radius_m: float, pivot_depth: float,
                 link: CameraLinkWriter, snapshots, clock=time.monotonic) -> None:
        self.settings, self.link, self._snapshots, self._clock = settings, link, snapshots, clock
        self.radius, self.pivot_depth = radius_m, pivot_depth
        rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(settings.seed).spawn(7)[1:]]
        look = SceneLook()
        floor = clutter_texture(look, rngs[0])
        self.cameras = tuple(VirtualCamera(cam, look, floor, rng)
                             for cam, rng in zip(cameras, rngs[1:3]))
        self.faults = CameraFaults(rngs[3], settings.dropout_rate, settings.outlier_rate,
                                   settings.latency_jitter, list(settings.blackouts))
        self._noise_rng, self.ball_noise_std = rngs[5], float(settings.ball_noise_std)
        self.t0 = clock()
        self.render_delay = render_delay(settings.latency, 1.0 / settings.frame_rate_hz)
        self.stop_event = threading.Event()
        self._pending: deque = deque()
        self._pending_ready = threading.Condition()
        self._render_times: deque = deque(maxlen=1 << 12)
        self.priorities: dict[str, str] = {}
        self.counts = dict.fromkeys(("frames", "published", "dropped_images", "blackout_frames",
                                     "outliers", "late_publish", "skipped_frames"), 0)
        # compile (or load) and warm every pass of the renderer, the ball's too, before the
        # clock starts and before the renderer's thread runs at a real-time priority
        surface = surface_frame(np.array([0.6, 0, 0.5, 0, 0]), 0.0)
        for camera in self.cameras:
            for ball in (None, transform_points(surface, np.array([[0.0, 0.0, radius_m]]))[0]):
                camera.render(ball, surface, radius_m)

    def render_frame(self, index: int, snap: CameraSnapshot) -> tuple | None:
        """(due time, link.publish arguments) of one frame, or None when it never arrives."""
        plan = self.plan_frame(index, snap)
        return None if plan is None else self.draw(plan)

    def plan_frame(self, index: int, snap: CameraSnapshot) -> tuple | None:
        """What one frame shows (every random draw but the cameras' own noise, in trigger
        order): the arguments of :meth:`draw`, or None when the frame never arrives."""
        faults = self.faults
        self.counts["frames"] += 1
        if faults.in_blackout(snap.time - self.t0):
            self.counts["blackout_frames"] += 1
            return None
        lost = [faults.draw(faults.dropout_rate) for _ in self.cameras]
        self.counts["dropped_images"] += sum(lost)
        if all(lost):
            return None
        flags, truth = FrameFlag.NONE, snap.ball_world
        shown = truth
        surface = surface_frame(snap.pose, self.pivot_depth)
        if truth is None:
            flags |= FrameFlag.NO_BALL
        elif faults.draw(faults.outlier_rate):
            angle, distance = faults.uniform(0, 2 * np.pi), faults.uniform(0.05, 0.15)
            shown = truth + surface[:3, :2] @ (distance * np.array([np.cos(angle), np.sin(angle)]))
            flags |= FrameFlag.OUTLIER
            self.counts["outliers"] += 1
        elif self.ball_noise_std > 0:
            shown = truth + surface[:3, :2] @ self._noise_rng.normal(0.0, self.ball_noise_std, 2)
        due = snap.time + self.settings.latency + faults.uniform(-1, 1) * faults.latency_jitter
        return due, index, snap, shown, surface, lost, flags

    def draw(self, plan: tuple) -> tuple:
        """(due time, link.publish arguments) of a frame :meth:`plan_frame` planned: its two
        images rendered (each camera's frames in order: their noise is drawn here)."""
        due, index, snap, shown, surface, lost, flags = plan
        images = [None if miss else camera.render(shown, surface, self.radius)
                  for camera, miss in zip(self.cameras, lost)]
        return due, (index, snap.time, images[0], images[1], flags, snap.ball_world, snap.pose)

    def _camera_loop(self) -> None:
        # cameras keep their frame rate whatever else the host does (below the loop's priority)
        self.priorities["render"] = request_priority("virtual cameras' renderer",
                                                     realtime=priority.RENDER, nice=-10)
        period = 1.0 / self.settings.frame_rate_hz
        index = 0
        while not self.stop_event.is_set():
            wait = self.t0 + index * period - self._clock()
            if wait > 0 and self.stop_event.wait(wait):
                break
            if wait < -_CAPTURE_TOLERANCE:  # rendering fell behind: those triggers are lost,
                skipped = math.ceil(-wait / period)  # as a camera loses a frame it cannot take
                self.counts["skipped_frames"] += skipped
                index += skipped
                continue
            snap = self._snapshots()
            index += 1
            if snap is None:
                continue
            if self.render_delay > 0 and self.stop_event.wait(self.render_delay):
                break  # (the scene is the one at the trigger; only the drawing waits)
            started = time.perf_counter()
            frame = self.render_frame(index - 1, snap)
            self._render_times.append(time.perf_counter() - started)
            if frame is not None:
                with self._pending_ready:
                    last = self._pending[-1][0] if self._pending else -math.inf
                    self._pending.append((max(frame[0], last), frame[1]))
                    self._pending_ready.notify()

    def _publish_loop(self) -> None:
        self.priorities["publish"] = request_priority("virtual cameras' publisher",
                                                      realtime=priority.PUBLISH, nice=-10)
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

    def command(self, message: dict[str, Any]) -> dict[str, Any]:
        """Apply one camera command; returns the answer (``ok`` False for an unknown one)."""
        t, faults, kind = self._clock() - self.t0, self.faults, message.get("fault")
        if message.get("status"):
            return {"ok": True, "camera_counts": dict(self.counts),
                    "render_time": percentiles(self._render_times),
                    "camera_priorities": dict(self.priorities)}
        if kind == "blackout":
            start = t + float(message.get("delay", 0.0))
            duration = float(message.get("duration", 0.3))
            faults.blackouts.append((start, duration))
            return {"ok": True, "start": start, "duration": duration}
        rates = {"dropout": "dropout_rate", "outlier": "outlier_rate"}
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
                                      "ballbal.rig.virtual.rig for the commands"}

    def start(self, t0: float) -> list[threading.Thread]:
        """Start rendering and publishing on the grid t0 + k / frame_rate_hz."""
        self.t0 = t0
        threads = [threading.Thread(target=self._camera_loop, name="camera", daemon=True),
                   threading.Thread(target=self._publish_loop, name="publish", daemon=True)]
        for thread in threads:
            thread.start()
        return threads


class LockstepCameras:
    """The cameras of a lockstep rig, ticked by its KRC thread (see the module docstring).

    At the first tick at or after each trigger (k / ``frame_rate_hz``) the newest snapshot is
    planned (:meth:`CameraRig.plan_frame`, faults and all) and handed to the drawing worker
    (:meth:`CameraRig.draw`); at the first tick at or after
    its due time (capture + latency + jitter) the frame is published, or, when it never came
    (a blackout, both images dropped), a :attr:`~ballbal.rig.virtual.camera_link.FrameFlag.MISSING`
    slot with its capture time; then the tick waits until the reader is done with it (up to
    ``step_timeout`` s of wall time; counted in ``counts["step_timeouts"]``).

    Parameters
    ----------
    cameras : the :class:`CameraRig` (its clock the virtual one; its threads never started).
    stop : an Event that ends the waits.
    step_timeout : s of wall time to wait for the loop's step.
    """

    def __init__(self, cameras: CameraRig, stop: threading.Event, step_timeout: float) -> None:
        self.cameras, self.link, self._stop = cameras, cameras.link, stop
        self.step_timeout = step_timeout
        self._period = 1.0 / cameras.settings.frame_rate_hz
        self._index = 0
        self._pending: deque = deque()
        self._worker = ThreadPoolExecutor(1, thread_name_prefix="lockstep-cameras")
        #: step_wait_us: wall time spent waiting for the loop's steps
        self.counts = {"step_timeouts": 0, "missing_slots": 0, "step_wait_us": 0}

    def wait_for_reader(self) -> bool:
        """Wait (until ``stop``) for the loop to attach to the link; True once it has."""
        while not self._stop.is_set():
            if self.link.wait_acknowledged(0, 0.5, self._stop):
                return True
        return False

    def tick(self, t: float, scene) -> None:
        """The cameras' work at the virtual time ``t``, s (``scene()``: the
        :class:`CameraSnapshot` now, asked for at triggers only)."""
        cameras = self.cameras
        while t + 1e-9 >= self._index * self._period:
            snap = scene()
            plan = cameras.plan_frame(self._index, snap)
            if plan is None:
                due = snap.time + cameras.settings.latency
                frame = (self._index, snap.time, None, None, FrameFlag.MISSING, snap.ball_world,
                         snap.pose)
            else:
                due, frame = plan[0], self._worker.submit(self._draw, plan)
            last = self._pending[-1][0] if self._pending else -math.inf
            self._pending.append((max(due, last), frame))
            self._index += 1
        while self._pending and self._pending[0][0] <= t + 1e-9:
            _, frame = self._pending.popleft()
            if not isinstance(frame, tuple):
                frame = frame.result()
            self.link.publish(*frame)
            if frame[4] & FrameFlag.MISSING:
                self.counts["missing_slots"] += 1
            else:
                cameras.counts["published"] += 1
            started = time.monotonic()
            if not self.link.wait_acknowledged(self.link.published, self.step_timeout,
                                               self._stop) and not self._stop.is_set():
                self.counts["step_timeouts"] += 1
            self.counts["step_wait_us"] += round(1e6 * (time.monotonic() - started))

    def _draw(self, plan: tuple) -> tuple:
        started = time.perf_counter()
        frame = self.cameras.draw(plan)[1]
        self.cameras._render_times.append(time.perf_counter() - started)
        return frame

    def command(self, message: dict[str, Any]) -> dict[str, Any]:
        """A camera command (:meth:`CameraRig.command`); ``start`` and ``stop`` are the rig's."""
        if "start" in message or message.get("stop"):
            return {"ok": True}
        answer = self.cameras.command(message)
        if message.get("status"):
            answer["camera_counts"] = {**answer["camera_counts"], **self.counts}
        return answer

    def stop(self) -> None:
        """Stop the drawing worker, remove the camera link."""
        self._worker.shutdown(cancel_futures=True)
        self.link.close()
