"""The real rig's camera path: a recorded stereo sequence replayed at its capture times, paired
by capture time, through ``ballbal run --rig real --shadow`` against the simulated KRC.

The recording is the virtual rig's renderer (:class:`~ballbal.rig.virtual.render.VirtualCamera`)
drawing a basketball that rolls a circle on the plate at home (0.26 m/s, 5 mm a frame), written
as two folders of Bayer bitmaps with a ``timestamps.csv`` each. The left camera's reads are slowed
by up to 30 ms at random; the journal's ball positions must still match the recording's truth.
That test runs in real time (the loop, its FRI client and the simulated KRC on a shared host):
a run the host stalled for longer than :data:`HOST_STALL_S` is skipped with the stall, never
passed. The pairing itself is tested deterministically too, on an injected clock, with the
same folders and the same slowed reads.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest
import typer
import yaml
from typer.testing import CliRunner

from ballbal import cli_rig
from ballbal.config import BALLS_DIR, load_experiment
from ballbal.errors import UserError
from ballbal.model.ball import ball_world_position
from ballbal.packaged import VIRTUAL_RIG_CALIBRATION
from ballbal.rig.runtime import run as rig_run
from ballbal.rig.runtime.camera_pairs import StereoCameraReader
from ballbal.rig.runtime.journal import read_events, read_journal
from ballbal.rig.runtime.run import colour_model_file, execute_run
from ballbal.rig.virtual.cameras import surface_frame
from ballbal.rig.virtual.render import VirtualCamera
from ballbal.rig.virtual.rig import home_pose
from ballbal.vision import sources
from ballbal.vision.ball_model import load_colour_model
from ballbal.vision.calib_file import load_stereo_rig
from ballbal.vision.render import SceneLook, clutter_texture
from run_checks import SIMULATED_KRC

PERIOD = 0.02
N_FRAMES = 120  # 2.4 s
CIRCLE_RADIUS = 0.1   # m
CIRCLE_PERIOD = 2.4   # s: 0.26 m/s
MAX_READ_DELAY = 0.03  # s, the slowed camera's extra time per read
#: s without a loop step that marks the host as stalled (five frames; a slowed read is 1.5).
HOST_STALL_S = 0.1


def _ball_xy(t: np.ndarray) -> np.ndarray:
    """(n, 2) the ball's position on the plate, m, at times t (n,)."""
    angle = 2 * np.pi * t / CIRCLE_PERIOD
    return CIRCLE_RADIUS * np.stack([np.cos(angle), np.sin(angle)], axis=1)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    """Two folders of a rendered rolling ball, the experiment, the calibration and the truth."""
    root = tmp_path_factory.mktemp("recording")
    (root / "ball.colour.yaml").write_text((BALLS_DIR / "basketball.colour.yaml").read_text())
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:  # a free port for FRI
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    (root / "experiment.yaml").write_text(
        "name: replay\nball: basketball\nvision: {colour_model: ball.colour.yaml}\n"
        f"rig:\n  fri: {{client_port: {port}, command_timeout: 10.0}}\n")
    experiment = load_experiment(root / "experiment.yaml")
    calibration = yaml.safe_load(VIRTUAL_RIG_CALIBRATION.read_text())
    calibration["provenance"]["command"] = "rendered for the replay test"
    (root / "calibration.yaml").write_text(yaml.safe_dump(calibration))
    params = experiment.model_params
    pose = np.array(home_pose(params))
    surface = surface_frame(pose, params.plate.pivot_depth)
    look, rngs = SceneLook(), [np.random.default_rng(s) for s in (1, 2, 3)]
    floor = clutter_texture(look, rngs[0])
    cameras = [VirtualCamera(camera, look, floor, rng)
               for camera, rng in zip(load_stereo_rig(VIRTUAL_RIG_CALIBRATION), rngs[1:])]
    times = 7.5 + PERIOD * np.arange(N_FRAMES)  # the recording's own clock
    truth = np.array([ball_world_position(np.array([x, y, 0, 0]), pose, params)
                      for x, y in _ball_xy(times - times[0])])
    for side, camera in zip(("left", "right"), cameras):
        folder = root / side
        folder.mkdir()
        for k, ball in enumerate(truth):
            cv2.imwrite(str(folder / f"{side}_{k:04d}.bmp"),
                        camera.render(ball, surface, params.ball.radius))
        (folder / "timestamps.csv").write_text(
            "name,time_s\n" + "".join(f"{side}_{k:04d}.bmp,{t:.6f}\n" for k, t in enumerate(times)))
    return dict(root=root, port=port, pose=pose, truth=truth, times=times)


class SlowedSource:
    """A source whose reads take up to ``MAX_READ_DELAY`` s longer, at random (``delay``
    injected: a fake clock's advance, or a real sleep)."""

    def __init__(self, source, delay, seed: int = 7) -> None:
        self.source, self.delay = source, delay
        self.rng = np.random.default_rng(seed)
        self.playback = source.playback

    def read(self):
        self.delay(self.rng.uniform(0.0, MAX_READ_DELAY))
        return self.source.read()

    def close(self) -> None:
        self.source.close()


class FakeTime:
    """A clock that only ``advance`` (the sources' sleep and the slowed reads) moves."""

    def __init__(self) -> None:
        self.now = 50.0

    def clock(self) -> float:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += seconds


def _frame_index(capture: float, origin: tuple[float, float]) -> int:
    """The recording's frame index of a capture time (s, the loop's clock) on a playback that
    started at ``origin`` (monotonic s, recorded s; the recording's frame 0 is at 7.5 s)."""
    start, recorded = origin
    zero = start + 7.5 - recorded  # frame 0 on the loop's clock
    k = int(round((capture - zero) / PERIOD))
    assert abs(capture - (zero + k * PERIOD)) < 1e-6  # a recorded capture time, exactly
    return k


class LosingSource:
    """A source that loses its frame ``lost``."""

    def __init__(self, source, lost: int) -> None:
        self.source, self.lost = source, lost

    def read(self):
        frame = self.source.read()
        return self.source.read() if frame is not None and frame.index == self.lost else frame

    def close(self) -> None:
        self.source.close()


def test_pairing_with_a_slowed_camera_on_an_injected_clock(recording):
    """Both cameras read in one thread, the left one slowed by up to 30 ms a read (a stereo
    pair then takes longer than a frame): every recorded frame still pairs with its own
    partner, and the frame the right camera lost is one dropout, not a shift."""
    fake = FakeTime()
    left, right = sources.open_stereo_sources(str(recording["root"] / "left"),
                                              str(recording["root"] / "right"),
                                              clock=fake.clock, sleep=fake.advance)
    pairer = sources.StereoPairer(0.005)
    pairs = list(sources.stereo_pairs(SlowedSource(left, fake.advance),
                                      LosingSource(right, 37), pairer))
    assert fake.now - 50.0 > N_FRAMES * PERIOD  # the reads fell behind the recording
    assert [(p.left.index, p.right.index) for p in pairs] == [
        (k, k) for k in range(N_FRAMES) if k != 37]
    assert (pairer.unpaired_left, pairer.unpaired_right) == (1, 0)
    assert [_frame_index(p.timestamp, left.playback.origin) for p in pairs[:40]] == [
        k for k in range(41) if k != 37]


def test_reader_threads_pair_by_capture_time_and_number_the_frames():
    """The reader's threads, the sources scripted (no clock): the right camera's frame 3 is
    lost, so pair 3 is a gap in the index, and no pair is shifted."""
    class Scripted:
        def __init__(self, indices, offset):
            self.frames = [sources.Frame(np.full((2, 2), k, np.uint8), 10.0 + offset + PERIOD * k,
                                         k) for k in indices]

        def read(self):
            return self.frames.pop(0) if self.frames else None

        def close(self):
            pass

    left, right = Scripted(range(8), 0.0), Scripted([0, 1, 2, 4, 5, 6, 7], 0.0005)
    reader = StereoCameraReader(left, right, 0.005, PERIOD, clock=lambda: 99.0, keep=16)
    frames = []
    while (frame := reader.read(None)) is not None:
        frames.append(frame)
    assert reader.ended
    assert [f.index for f in frames] == [0, 1, 2, 4, 5, 6, 7]
    assert all(int(f.left.image[0, 0]) == f.index == f.right.index for f in frames)
    assert frames[1].capture_time == pytest.approx(10.02025) and frames[1].publish_time == 99.0
    assert reader.counts["unpaired_left"] == 1 and reader.counts["paired"] == 7


def test_an_unreadable_image_of_a_recording_reaches_the_loop(tmp_path):
    for side in ("left", "right"):
        (tmp_path / side).mkdir()
        for k in range(3):
            cv2.imwrite(str(tmp_path / side / f"{k}.bmp"), np.zeros((4, 4), np.uint8))
    (tmp_path / "right" / "1.bmp").write_text("not pixels")
    fake = FakeTime()
    reader = StereoCameraReader(*sources.open_stereo_sources(
        str(tmp_path / "left"), str(tmp_path / "right"), clock=fake.clock, sleep=fake.advance),
        0.005, PERIOD)
    frames = []
    with pytest.raises(UserError, match=r"right/1.bmp: not a readable image"):
        while True:  # a read gives a pair, None once the sources have ended, or the error
            frames.append(reader.read(None))
    reader.close()
    assert all(f is None or f.index == 0 for f in frames)  # at most pair 0 came before it


def test_colour_model_from_the_option_the_experiment_or_the_ball(recording, tmp_path):
    experiment = load_experiment(recording["root"] / "experiment.yaml")
    assert colour_model_file(experiment) == recording["root"] / "ball.colour.yaml"
    option = tmp_path / "mine.colour.yaml"
    option.write_text("format: nonsense\n")
    assert colour_model_file(experiment, option) == option
    with pytest.raises(UserError, match=r"mine.colour.yaml: ") as caught:  # a bad one: one line
        load_colour_model(option)
    assert "\n" not in str(caught.value)
    with pytest.raises(UserError, match=r"^--colour-model: .*missing.yaml: no such file"):
        colour_model_file(experiment, tmp_path / "missing.yaml")
    (tmp_path / "e.yaml").write_text("name: e\nvision: {colour_model: nowhere.yaml}\n")
    with pytest.raises(UserError, match=r"e.yaml: vision.colour_model: .*nowhere.yaml: no such"):
        colour_model_file(load_experiment(tmp_path / "e.yaml"))
    (tmp_path / "f.yaml").write_text("name: f\n")
    assert colour_model_file(load_experiment(tmp_path / "f.yaml")) == \
        BALLS_DIR / "basketball.colour.yaml"
    for text, message in (("vision: {colour_model: ''}", "vision.colour_model: must be a file"),
                          ("vision: {colour: a.yaml}", "vision.colour: unknown key")):
        (tmp_path / "g.yaml").write_text(f"name: g\n{text}\n")
        with pytest.raises(UserError, match=message):
            load_experiment(tmp_path / "g.yaml")


def _cli():
    app = typer.Typer(pretty_exceptions_enable=False)
    cli_rig.register(app)
    app.command("noop")(lambda: None)  # a second command keeps typer from flattening the app
    return app


def test_the_colour_model_option_is_passed_on(recording, monkeypatch, tmp_path):
    seen = {}

    def fake(experiment, **kwargs):
        seen.update(kwargs)
        return rig_run.RunOutcome(tmp_path, "the cameras' recording ended", True, {})

    monkeypatch.setattr(rig_run, "execute_run", fake)
    model = recording["root"] / "ball.colour.yaml"
    result = CliRunner().invoke(_cli(), ["run", "--rig", "real", "--shadow",
                                         "--colour-model", str(model)])
    assert result.exit_code == 0, result.output
    assert seen["colour_model"] == model


def test_two_folders_of_different_lengths_end_the_run_before_it_starts(recording, tmp_path):
    short = tmp_path / "short"
    short.mkdir()
    for path in sorted((recording["root"] / "right").glob("*.bmp"))[:50]:
        (short / path.name).write_bytes(path.read_bytes())
    result = CliRunner().invoke(_cli(), [
        "run", str(recording["root"] / "experiment.yaml"), "--rig", "real", "--shadow",
        "--krc-address", "127.0.0.1", "--camera-left", str(recording["root"] / "left"),
        "--camera-right", str(short), "--calibration", str(recording["root"] / "calibration.yaml"),
        "--out", str(tmp_path / "runs"), "--no-status", "--no-figures"])
    assert result.exit_code == 1, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and "has 120 images" in lines[0] and "has 50" in lines[0], lines
    assert not (tmp_path / "runs").exists()  # refused before anything started




@pytest.fixture
def simulated_krc(recording):
    """The simulated KRC at the recording's plate pose, sending to the run's FRI port."""
    process = subprocess.Popen(
        [sys.executable, "-c", SIMULATED_KRC, ",".join(map(str, recording["pose"])),
         str(recording["port"]), "60"],
        env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)})
    yield process  # the run waits for its first packet (rig.fri.command_timeout)
    process.kill()
    process.wait()


def test_replay_through_a_shadow_run_matches_the_truth(recording, simulated_krc, tmp_path,
                                                       monkeypatch):
    opened = []
    open_stereo_sources = sources.open_stereo_sources

    def slowed(*args, **kwargs):
        left, right = open_stereo_sources(*args, **kwargs)
        opened.append(left.playback)
        return SlowedSource(left, time.sleep), right

    monkeypatch.setattr(sources, "open_stereo_sources", slowed)
    outcome = execute_run(recording["root"] / "experiment.yaml", rig="real", shadow=True,
                          krc_address="127.0.0.1", duration=N_FRAMES * PERIOD + 5.0,
                          camera_left=str(recording["root"] / "left"),
                          camera_right=str(recording["root"] / "right"),
                          calibration_path=recording["root"] / "calibration.yaml",
                          out=tmp_path, status=False, figures=False)
    journal = read_journal(outcome.directory / "journal.csv")
    steps = journal["t"].to_numpy()
    stall = float(np.diff(steps).max()) if len(steps) > 1 else np.inf
    if stall > HOST_STALL_S:
        pytest.skip(f"the host stalled the loop for {stall * 1e3:.0f} ms (load average "
                    f"{os.getloadavg()[0]:.1f})")
    assert outcome.reason == "the cameras' recording ended"
    assert (outcome.directory / "colour_model.yaml").is_file()
    framed = journal[journal["frame_ok"] == 1]
    seen = framed[np.isfinite(framed["p_world_x"])]
    origin = opened[0].origin
    errors = {}
    for capture, p_world in zip(seen["t_capture"],
                                seen[["p_world_x", "p_world_y", "p_world_z"]].to_numpy()):
        k = _frame_index(capture, origin)
        errors[k] = float(np.linalg.norm(p_world - recording["truth"][k]))
    first, last = (_frame_index(t, origin) for t in framed["t_capture"].iloc[[0, -1]])
    span = last - first + 1
    rms = float(np.sqrt(np.mean(np.square(list(errors.values())))))
    seen_fraction = len(errors) / span
    end = next(e for e in read_events(outcome.directory / "events.jsonl") if e["kind"] == "end")
    print(f"replayed {span} of {N_FRAMES} frames: seen {seen_fraction:.1%}, RMS "
          f"{rms * 1e3:.2f} mm; cameras {end['cameras']}")
    assert span >= 0.75 * N_FRAMES
    assert rms <= 0.003
    assert seen_fraction >= 0.95
