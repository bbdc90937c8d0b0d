"""The virtual rig: its renderer against the reference, its ball against physics, and the
process against an FRI client, the vision pipeline and its faults."""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from dataclasses import asdict

import cv2
import numpy as np
import pytest

from ballbal.config import default_experiment
from ballbal.errors import ConfigError
from ballbal.packaged import BALLS_DIR, VIRTUAL_RIG_CALIBRATION
from ballbal.rig.virtual.ball import VirtualBall
from ballbal.rig.virtual.camera_link import CameraLinkReader, CameraLinkWriter, FrameFlag
from ballbal.rig.virtual.cameras import CameraRig, CameraSettings, CameraSnapshot, LockstepCameras
from ballbal.rig.virtual.process import start_virtual_rig
from ballbal.rig.virtual.render import VirtualCamera
from ballbal.rig.virtual.rig import VirtualRig, VirtualRigSettings, settings_from_mapping
from ballbal.robot import fri_protocol as fp
from ballbal.robot.fri_thread import FriClient
from ballbal.robot.transport import UdpTransport
from ballbal.vision.ball_model import load_colour_model
from ballbal.vision.calib_file import load_stereo_rig
from ballbal.vision.detect import find_ball
from ballbal.vision.render import BallScene, SceneLook, clutter_texture, world_from_plate_home
from ballbal.vision.scene_samples import random_placement
from ballbal.vision.triangulate import Quality, triangulate

from host_timing import krc_held_up

COLOUR_MODEL = BALLS_DIR / "basketball.colour.yaml"
EXPERIMENT = default_experiment()
RADIUS = EXPERIMENT.ball.radius


# --- parts, in this process ---------------------------------------------------------------------

def test_fast_camera_matches_the_reference_renderer():
    left, _ = load_stereo_rig(VIRTUAL_RIG_CALIBRATION)
    look = SceneLook(noise_std_dn=0.0)
    floor = clutter_texture(look, np.random.default_rng(1))
    reference = BallScene(left, look, floor, np.random.default_rng(2))
    fast = VirtualCamera(left, look, floor, np.random.default_rng(2))
    plate = world_from_plate_home()
    tilt = np.array([0.05, -0.08])
    c, s = np.cos(tilt), np.sin(tilt)
    plate[:3, :3] = np.array([[c[1], 0, s[1]], [0, 1, 0], [-s[1], 0, c[1]]]) @ np.array(
        [[1, 0, 0], [0, c[0], -s[0]], [0, s[0], c[0]]])
    ball = plate[:3, :3] @ np.array([0.1, -0.05, RADIUS]) + plate[:3, 3]
    # and a ball falling past the plate's far edge, partly behind it
    falling, falling_plate = random_placement(np.random.default_rng(3), RADIUS, occluded=True)
    model = load_colour_model(COLOUR_MODEL)
    for shown, plate in ((ball, plate), (None, plate), (falling, falling_plate)):
        ours = fast.render(shown, plate, RADIUS)
        theirs = reference.render(shown, plate, RADIUS).image
        diff = np.abs(ours.astype(int) - theirs)
        assert np.mean(diff > 2) < 0.02, f"{np.mean(diff > 2):.2%} of pixels differ by > 2 DN"
        assert np.mean(diff) < 0.2
        # texture edges may be sampled differently; over 5 x 5 pixels the images agree
        blurred = [cv2.blur(im.astype(np.float32), (5, 5)) for im in (ours, theirs)]
        assert np.abs(blurred[0] - blurred[1]).max() <= 3.0
        views = [find_ball(im, left, model, RADIUS) for im in (ours, theirs)]
        if shown is None:
            assert views == [None, None]
        else:
            assert np.linalg.norm(views[0].centre_px - views[1].centre_px) < 0.02


def test_fast_camera_regions_of_interest_are_the_references():
    left, _ = load_stereo_rig(VIRTUAL_RIG_CALIBRATION)
    look = SceneLook()
    fast = VirtualCamera(left, look, clutter_texture(look, np.random.default_rng(1)),
                         np.random.default_rng(2))
    rng = np.random.default_rng(3)
    empty = 0
    for _ in range(300):  # points near the plate, off the image, behind the camera
        points = rng.normal([0.6, 0.0, 0.5], 0.8, (int(rng.integers(1, 5)), 3))
        reach = float(rng.choice([0.0, RADIUS]))
        roi = fast.scene._roi(points, reach)
        expected = [0] * 4 if roi is None else [roi[0].start, roi[0].stop, roi[1].start,
                                                 roi[1].stop]
        empty += roi is None
        assert list(fast._roi(left.cam_from_world, points, reach)) == expected
    assert 0 < empty < 300


def test_ball_on_a_tilted_plate_rolls_with_zeta_g_sin_alpha():
    """Fixed tilt: x_B(t) = zeta g sin(alpha) t^2 / 2 (physical model, flat plate)."""
    ball = VirtualBall(EXPERIMENT.model_params, substeps=2)
    plate = np.zeros(15)
    plate[4] = alpha = 0.05
    ball.place(0.0, 0.0, plate)
    for _ in range(250):  # 0.5 s at 2 ms
        ball.step(plate, plate, 0.002)
    expected = 0.5 * EXPERIMENT.ball.zeta * 9.81 * math.sin(alpha) * 0.5**2
    assert ball.state[0] == pytest.approx(expected, rel=1e-6)
    assert abs(ball.state[1]) < 1e-12
    ball.push((0.0, 3.0))
    for _ in range(100):
        ball.step(plate, plate, 0.002)
    assert ball.state is None and ball.gone_reason == "fell off"


def test_settings_from_mapping_validates_and_names_the_key():
    settings = settings_from_mapping({"latency": 0.05, "blackouts": [[1.0, 0.3]]})
    assert settings.blackouts == ((1.0, 0.3),)
    with pytest.raises(ConfigError, match=r"rig\.virtual\.pushes: unknown key"):
        settings_from_mapping({"pushes": [[2.0, 0.1, 0.0]]}, "exp.yaml")  # disturbances'
    with pytest.raises(ConfigError, match=r"rig\.virtual\.dropout_rate: .*\[0, 1\]"):
        settings_from_mapping({"dropout_rate": 1.5}, "exp.yaml")
    with pytest.raises(ConfigError, match=r"rig\.virtual\.latncy: unknown key"):
        settings_from_mapping({"latncy": 0.05}, "exp.yaml")
    with pytest.raises(ValueError, match="physics_rate_hz"):
        VirtualRigSettings(physics_rate_hz=500)


def _timed(rate_hz, ball_frames, **disturbances):
    return default_experiment(controller={"rate_hz": rate_hz}, delay={"ball_frames": ball_frames},
                              disturbances=disturbances)


def test_camera_timing_follows_the_experiment_unless_set_apart():
    followed = VirtualRigSettings(latency_jitter=0.01).following(_timed(40, 3))
    assert followed.frame_rate_hz == 40 and followed.latency == pytest.approx(0.075)
    assert followed.following(_timed(50, 1)) == followed  # resolved once, then kept
    # the true vision delay: the mismatch's frames more (or fewer, the jitter kept within it)
    late = _timed(40, 3, mismatch={"ball_delay_frames": 1})
    assert VirtualRigSettings().following(late).latency == pytest.approx(0.100)
    early = VirtualRigSettings(latency_jitter=0.01).following(
        _timed(50, 1, mismatch={"ball_delay_frames": -1}))
    assert early.latency == 0.0 and early.latency_jitter == 0.0
    # set apart: as given, the other one still derived (a latency set is the true one)
    apart = VirtualRigSettings(frame_rate_hz=25.0).following(late)
    assert apart.frame_rate_hz == 25.0 and apart.latency == pytest.approx(0.100)
    apart = VirtualRigSettings(latency=0.05).following(late)
    assert apart.frame_rate_hz == 40 and apart.latency == 0.05
    with pytest.raises(ConfigError,
                       match=r"rig\.virtual: latency: must be 0\.\.1 s.*give rig\.virtual"):
        VirtualRigSettings().following(_timed(5, 6))


class _RecordingLink:
    """A camera link that notes each publication's (index, capture time, publish time) on the
    virtual clock, with a reader that is always done with it."""

    def __init__(self, clock):
        self.clock, self.frames, self.published = clock, [], 0

    def publish(self, index, capture_time, *_):
        self.frames.append((index, capture_time, self.clock()))
        self.published += 1

    def wait_acknowledged(self, count, timeout, stop=None):
        return True

    def close(self):
        pass


@pytest.mark.parametrize("rate_hz, ball_frames", [(40, 3), (50, 2)])
def test_rig_cameras_render_at_the_controller_rate_with_the_experiments_delay(rate_hz,
                                                                               ball_frames):
    """The cameras of a lockstep rig, as its process builds them from the experiment, ticked
    every KRC cycle (2 ms) for 1 s of virtual time."""
    settings = VirtualRigSettings().following(_timed(rate_hz, ball_frames))
    now = [0.0]
    link = _RecordingLink(lambda: now[0])
    plate = np.array([0.6, 0.0, 0.5, 0.0, 0.0])
    rig = CameraRig(CameraSettings.from_mapping(asdict(settings)),
                    load_stereo_rig(VIRTUAL_RIG_CALIBRATION), RADIUS, 0.0, link, lambda: None,
                    clock=lambda: now[0])
    cameras = LockstepCameras(rig, threading.Event(), step_timeout=1.0)
    try:
        for k in range(501):
            now[0] = 0.002 * k
            cameras.tick(now[0], lambda: CameraSnapshot(now[0], plate, plate[:3] + [0, 0, RADIUS]))
    finally:
        cameras.stop()
    index, capture, publish = np.array(link.frames).T
    period, latency = 1.0 / rate_hz, ball_frames / rate_hz
    assert len(index) >= math.floor((1.0 - latency) / period)  # all but the last still due
    np.testing.assert_array_equal(index, np.arange(len(index)))
    # each frame captured at the first tick at or after its trigger, k / rate_hz ...
    assert np.all((capture - index * period >= -1e-9) & (capture - index * period < 0.002))
    # ... and published at the first tick at or after capture + latency
    assert np.all((publish - capture >= latency - 1e-9) & (publish - capture < latency + 0.002))


# --- faults, on rigs built in this process (no threads, no clock) ------------------------------

@pytest.fixture(scope="module")
def camera_rig():
    link = CameraLinkWriter(f"ballbal-test-local-{os.getpid()}")
    settings = VirtualRigSettings(blackouts=((1.0, 0.5),)).following(EXPERIMENT)  # 60 ms
    plate = np.array([0.6, 0.0, 0.5, 0.0, 0.0])
    snap = CameraSnapshot(0.0, plate, plate[:3] + [0.1, 0.05, RADIUS])
    rig = CameraRig(settings, load_stereo_rig(VIRTUAL_RIG_CALIBRATION), RADIUS, 0.0, link,
                    lambda: snap)
    rig.t0 = 0.0
    yield rig, snap
    link.close()


def _at(snap, t):
    return CameraSnapshot(t, snap.pose, snap.ball_world)


def test_dropouts_lose_single_images_at_their_rate(camera_rig):
    rig, snap = camera_rig
    rig.faults.dropout_rate = 0.3
    try:
        frames = [rig.render_frame(k, _at(snap, 0.02 * k)) for k in range(60)]
    finally:
        rig.faults.dropout_rate = 0.0
    arrived = [f for f in frames if f is not None]
    lost = sum(img is None for _, payload in arrived for img in payload[2:4])
    lost += 2 * (len(frames) - len(arrived))  # both images of a frame lost: nothing arrives
    assert 0.15 < lost / 120 < 0.45


def test_outliers_show_the_ball_5_to_15_cm_away(camera_rig):
    rig, snap = camera_rig
    left, right = rig.cameras[0].camera, rig.cameras[1].camera
    model = load_colour_model(COLOUR_MODEL)
    assert rig.command({"fault": "outlier", "rate": 1.0})["ok"]
    try:
        due, payload = rig.render_frame(0, snap)
    finally:
        rig.faults.outlier_rate = 0.0
    _, _, image_l, image_r, flags, truth, _ = payload
    assert flags & FrameFlag.OUTLIER
    measured = triangulate(find_ball(image_l, left, model, RADIUS),
                           find_ball(image_r, right, model, RADIUS), left, right)
    assert 0.045 < np.linalg.norm(measured.p_world - truth) < 0.155


def test_ball_noise_displaces_the_shown_ball_in_the_plate_by_its_std(camera_rig):
    rig, snap = camera_rig
    left, right = rig.cameras[0].camera, rig.cameras[1].camera
    model = load_colour_model(COLOUR_MODEL)
    rig.ball_noise_std = 0.015
    try:
        frames = [rig.render_frame(k, _at(snap, 0.01 * k)) for k in range(80)]  # before the blackout
    finally:
        rig.ball_noise_std = 0.0
    offsets = []
    for _, (_, _, image_l, image_r, flags, truth, _) in frames:
        assert not flags & FrameFlag.OUTLIER
        measured = triangulate(find_ball(image_l, left, model, RADIUS),
                               find_ball(image_r, right, model, RADIUS), left, right)
        offsets.append(measured.p_world - truth)
    offsets = np.array(offsets)  # the plate is level: its axes are the world's
    assert np.all(np.abs(offsets[:, 2]) < 0.002)  # in the plate, not off it
    assert np.all(np.abs(offsets[:, :2].mean(axis=0)) < 0.006)
    assert np.all((0.011 < offsets[:, :2].std(axis=0)) & (offsets[:, :2].std(axis=0) < 0.019))


def test_latency_jitter_and_scheduled_blackout(camera_rig):
    rig, snap = camera_rig
    assert rig.command({"fault": "jitter", "latency_jitter": 0.01})["ok"]
    try:
        delays = [rig.render_frame(k, _at(snap, 0.02 * k))[0] - 0.02 * k for k in range(20)]
    finally:
        rig.faults.latency_jitter = 0.0
    assert min(delays) >= 0.05 - 1e-9 and max(delays) <= 0.07 + 1e-9
    assert np.std(delays) > 0.002
    assert rig.render_frame(0, _at(snap, 1.2)) is None  # inside the blackout 1.0..1.5 s
    assert rig.render_frame(0, _at(snap, 1.6)) is not None
    assert not rig.command({"fault": "dropout", "rate": 2})["ok"]
    assert not rig.command({"fault": "nonsense"})["ok"]


class _NoCameras:
    def command(self, message):
        return {"ok": True, "camera_counts": {}, "render_time": {}}

    def stop(self):
        pass


def test_fri_loss_push_place_and_remove():
    transport = UdpTransport(("127.0.0.1", 0), peer=("127.0.0.1", 9), reply_to_sender=False)
    placed = default_experiment(disturbances={"placements": [
        {"time": 0.0, "position": [0.1, 0.05]}]})
    rig = VirtualRig(placed, VirtualRigSettings(), transport, lambda block: _NoCameras())
    try:
        rig._on_tick(rig.krc)  # places the ball
        assert rig.command({"fault": "fri_loss", "rate": 0.2})["ok"]
        for _ in range(1000):
            rig.transport.send(b"x")
        assert 150 < rig.transport.lost < 250
        assert rig.command({"push": [0.1, -0.2]})["ok"]
        before = rig.ball.state[2:4].copy()
        rig._on_tick(rig.krc)
        np.testing.assert_allclose(rig.ball.state[2:4] - before, [0.1, -0.2], atol=1e-3)
        assert rig.command({"remove_ball": True})["ok"]
        rig._on_tick(rig.krc)
        assert rig.ball.state is None and rig.snapshot.ball is None
        assert rig.block.read().ball_world is None
        assert rig.command({"place_ball": [0.0, 0.1]})["ok"]
        rig._on_tick(rig.krc)
        np.testing.assert_allclose(rig.ball.state[:2], [0.0, 0.1], atol=1e-6)
        np.testing.assert_allclose(rig.block.read().ball_world, [0.6, 0.1, 0.5 + RADIUS],
                                   atol=1e-4)
        assert rig.command({"place_ball": [0.0, 0.1, 0.2, -0.1]})["ok"]  # rolling in
        rig._on_tick(rig.krc)
        np.testing.assert_allclose(rig.ball.state[2:4], [0.2, -0.1], atol=2e-3)
        assert not rig.command({"place_ball": [0.0, 0.1, 0.2]})["ok"]
    finally:
        rig.close()
        transport.close()


def test_held_scenario_starts_the_balls_events_on_request():
    """``hold_scenario``: no ball and no push until ``{"scenario": "start"}``; then the
    experiment's events at their times from that moment (a rolling placement, a push)."""
    clock = [100.0]
    scenario = default_experiment(disturbances={
        "placements": [{"time": 0.0, "position": [0.05, 0.0], "velocity": [0.1, 0.0]}],
        "pushes": [{"time": 0.5, "dv": [0.0, 0.2]}]})
    transport = UdpTransport(("127.0.0.1", 0), peer=("127.0.0.1", 9), reply_to_sender=False)
    rig = VirtualRig(scenario, VirtualRigSettings(hold_scenario=True), transport,
                     lambda block: _NoCameras(), clock=lambda: clock[0])
    try:
        rig.t0 = 100.0
        clock[0] = 103.0  # 3 s of waiting for the loop: nothing happens to the ball
        rig._on_tick(rig.krc)
        assert rig.ball.state is None
        assert not rig.command({"scenario": "later"})["ok"]
        assert rig.command({"scenario": "start"})["scenario_start"] == pytest.approx(3.0)
        rig._on_tick(rig.krc)
        np.testing.assert_allclose(rig.ball.state[:4], [0.05, 0.0, 0.1, 0.0], atol=1e-3)
        clock[0] = 103.4
        rig._on_tick(rig.krc)
        assert abs(rig.ball.state[3]) < 1e-3  # the push is 0.5 s after the start
        clock[0] = 103.5
        rig._on_tick(rig.krc)
        assert rig.ball.state[3] == pytest.approx(0.2, abs=1e-3)
    finally:
        rig.close()
        transport.close()


# --- the process ----------------------------------------------------------------------------------

def test_rig_stops_after_its_duration():
    t0 = time.monotonic()
    handle = start_virtual_rig(EXPERIMENT, duration=1.0, client_port=0, timeout=120.0)
    assert handle.process.wait(10.0) == 0
    assert time.monotonic() - t0 < 150.0
    assert any(line.startswith("virtual rig stopped") and '"duration"' in line
               for line in handle.output)
    with pytest.raises(FileNotFoundError):
        CameraLinkReader(handle.camera_link_name)


def test_rig_stops_when_its_parent_dies():
    parent = subprocess.Popen([sys.executable, "-c", textwrap.dedent("""
        import time
        from ballbal.rig.virtual.process import start_virtual_rig
        handle = start_virtual_rig(duration=60.0, client_port=0, timeout=120.0)
        print(handle.pid, handle.camera_link_name, flush=True)
        time.sleep(60)
        """)], stdout=subprocess.PIPE, text=True)
    try:
        pid, name = parent.stdout.readline().split()
        pid = int(pid)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait()
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline and _alive(pid):
            time.sleep(0.05)
        assert not _alive(pid), "the rig outlived its parent"
        assert not os.path.exists(f"/dev/shm/{name}")
    finally:
        parent.kill()


@pytest.fixture(scope="module")
def rig():
    transport = UdpTransport(("127.0.0.1", 0), peer=("127.0.0.1", None))
    settings = VirtualRigSettings(seed=4)
    placed = default_experiment(disturbances={"placements": [
        {"time": 0.0, "position": [0.05, -0.03]}]})
    handle = start_virtual_rig(placed, settings,
                               client_port=transport.local_address[1], duration=120.0)
    reader = CameraLinkReader(handle.camera_link_name)
    client = FriClient(transport).start()
    yield handle, client, reader
    client.stop()
    reader.close()
    handle.stop()
    transport.close()


def _frames(reader, seconds, skip_queued=True):
    """The frames published during the next ``seconds`` (and the queued ones, if not skipped)."""
    if skip_queued:
        reader.latest()
    out, end = [], time.monotonic() + seconds
    while time.monotonic() < end:
        frame = reader.read(0.2)
        if frame is not None:
            out.append(frame)
    return out


def test_fri_command_mode_is_perfect_and_the_plate_follows(rig):
    handle, client, _ = rig
    session = client.session
    assert client.wait_for(lambda f: f.state == fp.FriState.MON, 10.0)
    home = session.feedback().msr_pose
    np.testing.assert_allclose(home, [0.6, 0.0, 0.5, 0.0, 0.0], atol=1e-3)
    session.request_command_mode()
    assert client.wait_for(lambda f: f.state == fp.FriState.CMD, 10.0)
    quality = session.feedback().quality
    if quality != fp.FriQuality.PERFECT:  # PERFECT is needed to enter, a stalled host loses it
        held = krc_held_up(handle.status())
        assert held is not None, f"command mode at {quality.name}, the rig kept real time"
        pytest.skip(f"the host held up the virtual rig's KRC: {held}")
    before = session.statistics().quality_seen
    target = home + np.array([0.02, 0.0, 0.0, 0.0, math.radians(1.0)])
    end = time.monotonic() + 1.5
    while time.monotonic() < end:
        session.set_target_pose(target)
        time.sleep(0.02)
    np.testing.assert_allclose(session.feedback().msr_pose, target, atol=1e-3)
    session.set_target_pose(home)
    status = handle.status()
    assert status["krc_state"] == "CMD" and status["krc_faults"] == []
    # PERFECT was needed to enter command mode; on a loaded machine late cycles may cost a few
    # answers afterwards (OK or BAD for a while), but the link never becomes UNACCEPTABLE and
    # the KRC never leaves command mode (benchmarks/bench_virtual_rig.py measures the jitter)
    after = session.statistics().quality_seen
    assert after["UNACCEPTABLE"] == before["UNACCEPTABLE"]
    # the ball rolls towards +x on a plate tilted by alpha_y > 0
    assert status["ball"][0] > 0.05 + 0.005
    print("KRC cycle jitter with rendering on:", status["cycle_jitter"])


def test_frames_at_50_hz_with_the_configured_latency(rig):
    _, _, reader = rig
    handle = rig[0]
    before = handle.status()["camera_counts"]
    frames = _frames(reader, 1.0)
    after = handle.status()["camera_counts"]
    # 50 frames a second; on a machine too busy to render them all, the rig counts the frames
    # it could not take (skipped), and those are the only ones missing
    skipped = after["skipped_frames"] - before["skipped_frames"]
    assert len(frames) + skipped >= 47, (len(frames), after)
    assert len(frames) >= 10
    captures = np.array([f.capture_time for f in frames])
    # captured on the 20 ms grid from t0 (at the last KRC tick before each grid time)
    phase = (captures - handle.t0) / 0.02
    assert np.all(np.abs(phase - np.round(phase)) * 0.02 < 0.006)
    latency = np.array([f.publish_time - f.capture_time for f in frames])
    assert np.median(latency) == pytest.approx(0.060, abs=0.003), latency
    assert np.percentile(latency, 90) < 0.060 + 0.015  # (a busy machine delays a few)
    arrival = time.monotonic() - frames[-1].publish_time
    assert arrival < 1.0


def test_rendered_ball_found_within_a_few_mm_of_the_truth(rig):
    handle, client, reader = rig
    client.session.set_target_pose([0.6, 0.0, 0.5, 0.0, 0.0])
    time.sleep(0.3)  # the plate levels (the ball of the FRI test rolled off meanwhile)
    placed = handle.control({"place_ball": [-0.08, 0.1]})
    assert placed["ok"]
    left, right = load_stereo_rig(VIRTUAL_RIG_CALIBRATION)
    model = load_colour_model(COLOUR_MODEL)
    errors = []
    for frame in _frames(reader, 0.6):
        if frame.capture_time < handle.t0 + placed["t"] + 0.01:
            continue
        assert frame.ball_world is not None and not frame.flags & FrameFlag.NO_BALL
        views = [find_ball(f.image, cam, model, RADIUS) for f, cam in
                 ((frame.left, left), (frame.right, right))]
        measurement = triangulate(*views, left, right)
        assert measurement.quality == Quality.OK
        errors.append(np.linalg.norm(measurement.p_world - frame.ball_world))
    assert len(errors) >= 5 and max(errors) < 0.005, errors


def test_blackout_and_removed_ball(rig):
    handle, _, reader = rig
    _frames(reader, 0.1)
    time.sleep(0.2)  # frames of these 0.2 s stay queued: the ones before the blackout
    answer = handle.control({"fault": "blackout", "duration": 0.3})
    assert answer["ok"]
    frames = _frames(reader, 0.8, skip_queued=False)
    captures = np.array([f.capture_time for f in frames]) - handle.t0
    start, end = answer["start"], answer["start"] + 0.3
    assert not ((captures >= start) & (captures < end)).any()
    assert captures[captures < start].max() > start - 0.1  # frames up to the blackout
    assert captures[captures >= end].min() < end + 0.1  # and right after it
    assert handle.control({"place_ball": [0.0, 0.0]})["ok"]
    assert handle.control({"remove_ball": True})["ok"]
    removed = handle.t0 + handle.status()["t"]
    left, right = load_stereo_rig(VIRTUAL_RIG_CALIBRATION)
    model = load_colour_model(COLOUR_MODEL)
    frames = [f for f in _frames(reader, 0.3) if f.capture_time > removed + 0.01]
    assert frames and all(f.flags & FrameFlag.NO_BALL and f.ball_world is None for f in frames)
    assert find_ball(frames[-1].left.image, left, model, RADIUS) is None
    assert find_ball(frames[-1].right.image, right, model, RADIUS) is None
    assert handle.status()["ball_gone"] == "taken off"
    assert not handle.control({"fault": "nonsense"})["ok"]  # answered by the camera process


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as stat:
            return stat.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def test_cycle_jitter_reads_the_newest_ticks_of_its_ring():
    now = [0.0]
    transport = UdpTransport(("127.0.0.1", 0), peer=("127.0.0.1", 9), reply_to_sender=False)
    rig = VirtualRig(EXPERIMENT, VirtualRigSettings(), transport, lambda block: _NoCameras(),
                     clock=lambda: now[0])
    try:
        rig._ticks = np.zeros(8)                 # a small ring: 20 ticks wrap it twice
        for k in range(40):
            now[0] = 0.002 * k + (0.001 if k >= 35 else 0.0)  # the 36th tick 1 ms late
            rig._on_tick(rig.krc)
            if k == 19:
                assert rig.cycle_jitter()["n"] == 7 and rig.cycle_jitter()["max"] < 1e-9
        jitter = rig.cycle_jitter()
        assert jitter["n"] == 7 and abs(jitter["max"] - 0.001) < 1e-9
    finally:
        rig.close()
        transport.close()
