"""A shadow run of the real rig on two fake GigE Vision cameras, for ``test_aravis_run``.

Run inside a network namespace of its own (:func:`fake_gige.in_network_namespace`: two
cameras need two addresses, GigE Vision's control port being fixed): starts Aravis' fake
cameras on 127.0.0.1 (left) and 127.0.0.2 (right), streaming the virtual rig's images of a
ball at rest at the plate's centre (:func:`ball_at_rest_images`), and the simulated KRC, then
``execute_run(rig="real", shadow=True)`` on ``aravis://`` sources; the right camera is killed
after ``KILL_AT_STEP`` loop steps. Prints one JSON line: the run's directory, how it ended, the
loop step at which the camera died.

    python aravis_rig.py ROOT      (ROOT holds experiment.yaml, calibration.yaml; runs/ goes there)
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import fake_gige
from run_checks import SIMULATED_KRC

#: Loop steps (one per frame, 50 Hz) before the right camera is killed, and the run's length.
KILL_AT_STEP = 100
DURATION_S = 4.0
#: s without a frame after which a camera counts as stopped.
CAMERA_TIMEOUT_S = 0.5



def ball_at_rest_images(experiment, root: Path) -> tuple[Path, Path]:
    """The two cameras' raw frames (``.npy`` in ``root``) of the ball at rest at the centre of
    the level plate at the KRC's home pose, rendered by the virtual rig's cameras for the
    calibration in ``root``: what the cameras of a rig holding a ball still would see."""
    import numpy as np

    from ballbal.model.ball import ball_world_position
    from ballbal.rig.virtual.cameras import surface_frame
    from ballbal.rig.virtual.render import VirtualCamera
    from ballbal.rig.virtual.rig import home_pose
    from ballbal.vision.calib_file import load_stereo_rig
    from ballbal.vision.render import SceneLook, clutter_texture

    params = experiment.model_params
    pose = np.array(home_pose(params))
    surface = surface_frame(pose, params.plate.pivot_depth)
    ball = ball_world_position(np.zeros(4), pose, params)
    look, rngs = SceneLook(), [np.random.default_rng(s) for s in (1, 2, 3)]
    floor = clutter_texture(look, rngs[0])
    paths = []
    for side, camera, rng in zip(("left", "right"), load_stereo_rig(root / "calibration.yaml"),
                                 rngs[1:]):
        paths.append(root / f"{side}.npy")
        np.save(paths[-1], VirtualCamera(camera, look, floor, rng).render(
            ball, surface, params.ball.radius))
    return paths[0], paths[1]


def main(root: Path) -> None:
    from ballbal.config import load_experiment
    from ballbal.rig.runtime.run import execute_run
    from ballbal.rig.virtual.rig import home_pose

    experiment = load_experiment(root / "experiment.yaml")
    left, right = ball_at_rest_images(experiment, root)
    cameras = [fake_gige.start("GV01", "127.0.0.1", image=left),
               fake_gige.start("GV02", "127.0.0.2", image=right)]
    krc = subprocess.Popen([sys.executable, "-c", SIMULATED_KRC,
                            ",".join(map(str, home_pose(experiment.model_params))),
                            str(experiment.rig.fri.client_port), "60"])
    killed: dict[str, float] = {}

    def kill_right(loop) -> None:
        if loop.steps == KILL_AT_STEP and not killed:
            cameras[1].kill()
            killed.update(step=loop.steps, t=loop.last["t"])

    spec = "aravis://{}?timeout_s=" + f"{CAMERA_TIMEOUT_S:g}"
    try:
        outcome = execute_run(root / "experiment.yaml", rig="real", shadow=True,
                              krc_address="127.0.0.1", duration=DURATION_S,
                              camera_left=spec.format(fake_gige.device_id("GV01")),
                              camera_right=spec.format(fake_gige.device_id("GV02")),
                              calibration_path=root / "calibration.yaml", out=root / "runs",
                              status=False, figures=False, on_step=kill_right)
    finally:
        krc.kill()
        for camera in cameras:
            fake_gige.stop(camera)
    print(json.dumps({"directory": str(outcome.directory), "reason": outcome.reason,
                      "stopped_cleanly": outcome.stopped_cleanly, "killed": killed}))


if __name__ == "__main__":
    main(Path(sys.argv[1]))
