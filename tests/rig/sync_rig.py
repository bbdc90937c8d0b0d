"""A deterministic rig in one thread for loop tests: simulated KRC, FRI session, plant, camera.

Time is a counter advanced in 2 ms FRI cycles. Per cycle the KRC ticks, the FRI session answers
(unless the packet is "lost"), and the ball integrates on the KRC's plate (the plant of
``model/plant.py``, its robot states overwritten with the KRC's plate, whose inner loop has the
experiment's poles). Every 20 ms a camera "captures" the ball; the frame arrives ``delay`` s
later. The fake vision turns the frame's true ball centre in W (plus seeded noise, outliers and
dropouts on request) into a stereo measurement, so the loop logic is tested without images.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from types import SimpleNamespace

import numpy as np

from ballbal.model import ball as ball_model
from ballbal.model import plant
from ballbal.model.state import BALL_POS, POSE, RATE, ACCEL, state_names
from ballbal.robot import limits as lim
from ballbal.robot.fri_client import FriSession
from ballbal.robot.fri_records import ClientConfig
from ballbal.robot.krc_sim import KrcConfig, KrcSimulator
from ballbal.vision.triangulate import BallMeasurement, Quality

HOME = np.array([0.6, 0.0, 0.5, 0.0, 0.0])
CYCLE = 0.002
FRAME = 0.02


@dataclass
class Frame:
    index: int
    left: object
    right: object
    capture_time: float
    publish_time: float
    ball_world: np.ndarray | None
    plate_pose: np.ndarray


class FakeVision:
    """Measurement = the frame's true ball (W) + noise; None when no ball is in the frame."""

    def __init__(self, rng: np.random.Generator, noise: float = 0.002,
                 outlier_rate: float = 0.0) -> None:
        self.rng, self.noise, self.outlier_rate = rng, noise, outlier_rate

    def see(self, frame, predicted):
        if frame.ball_world is None or frame.left is None or frame.right is None:
            return None, None, BallMeasurement(None, None, Quality.LOST)
        p = frame.ball_world + self.rng.normal(0.0, self.noise, 3)
        if self.rng.random() < self.outlier_rate:
            p = p + np.array([0.12, -0.08, 0.0])
        view = SimpleNamespace(centre_px=np.array([320.0, 240.0]), radius_px=40.0)
        return view, view, BallMeasurement(p, np.eye(3) * self.noise**2, Quality.OK)


class SyncRig:
    """The deterministic rig; see the module docstring.

    Parameters
    ----------
    experiment : gives the plant (ball, variant, robot poles).
    limits : the FRI session's Cartesian limits.
    ball : (2,) initial ball position in P, m; None: no ball on the plate.
    delay : camera latency, s.
    """

    def __init__(self, experiment, limits, ball=(0.0, 0.0), delay: float = 0.06,
                 seed: int = 0) -> None:
        self.t = 0.0
        self.model_params = experiment.model_params
        self.params = plant.compiled(experiment.model_params)
        poles = experiment.robot.table[0]
        self.krc = KrcSimulator(KrcConfig(home_pose=tuple(HOME), poles=poles),
                                np.random.default_rng(seed))
        self.session = FriSession(ClientConfig(limits=limits), clock=lambda: self.t)
        self.rng = np.random.default_rng(seed + 1)
        self.x = np.zeros(len(state_names(experiment.model_params.has_spin)))
        self.on_plate = ball is not None
        if ball is not None:
            self.x[BALL_POS] = ball
        self.delay = delay
        self.packet_loss = 0.0
        self.stalls: list[tuple[float, float]] = []  # (from, to) s: the PC answers nothing
        self.dropout_rate = 0.0
        self.blackout: tuple[float, float] | None = None
        self._frames: deque[Frame] = deque()
        self._next_capture = FRAME
        self._captures = 0
        self.sent: list[tuple[float, np.ndarray]] = []

    def ball_world(self) -> np.ndarray | None:
        if not self.on_plate:
            return None
        return ball_model.ball_world_position(self.x[BALL_POS], self.krc.plate.pose,
                                              self.model_params)  # flat or rounded plate

    def cycle(self) -> None:
        """One FRI cycle of 2 ms."""
        self.t += CYCLE
        packet = self.krc.tick(self.t)
        stalled = any(start <= self.t < end for start, end in self.stalls)
        if packet is not None and self.rng.random() >= self.packet_loss and not stalled:
            answer = self.session.receive(packet, self.t)
            if answer is not None:
                self.sent.append((self.t, np.frombuffer(bytes(answer), "<f4", 12, 172)
                                  .reshape(3, 4).astype(float)))
                self.krc.receive(bytes(answer), self.t)
        plate = self.krc.plate
        self.x[POSE], self.x[RATE], self.x[ACCEL] = plate.pose - HOME, plate.rate, plate.accel
        if self.on_plate:
            target = lim.pose_from_frame(self.sent[-1][1]) - HOME if self.sent else np.zeros(5)
            self.x = plant.step(self.x, target, CYCLE, self.params, substeps=1)
            if np.abs(self.x[BALL_POS]).max() > 0.3:
                self.on_plate = False
        if self.t + 1e-9 >= self._next_capture:
            self._capture()
            self._next_capture += FRAME

    def _capture(self) -> None:
        self._captures += 1
        blacked = self.blackout is not None and self.blackout[0] <= self.t < self.blackout[1]
        if blacked:
            return
        dropped = self.rng.random() < self.dropout_rate
        ball = self.ball_world()
        self._frames.append(Frame(self._captures, None if dropped else object(), object(), self.t,
                                  self.t + self.delay, ball, self.krc.plate.pose.copy()))

    def next_frame(self, timeout: float) -> Frame | None:
        """Advance until a frame arrives (returned) or ``timeout`` s pass (None)."""
        deadline = self.t + timeout
        while self.t < deadline - 1e-9:
            if self._frames and self._frames[0].publish_time <= self.t + 1e-9:
                return self._frames.popleft()
            self.cycle()
        return None


def start_commanding(rig: SyncRig, timeout: float = 2.0) -> bool:
    """Cycle until the session commands (request sent first)."""
    rig.session.request_command_mode()
    for _ in range(int(timeout / CYCLE)):
        rig.cycle()
        feedback = rig.session.feedback()
        if feedback is not None and feedback.commanding:
            return True
    return False


class RigReader:
    """The frame reader the loop's ``drive`` expects, on a :class:`SyncRig`."""

    def __init__(self, rig: SyncRig) -> None:
        self.rig = rig

    def read(self, timeout):
        return self.rig.next_frame(timeout)

    def latest(self):
        return None

