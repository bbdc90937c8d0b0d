"""Bad files and usage mistakes: each is one line on stderr, exit code 1 (2 for usage), never a
traceback, never a hang.

The table runs in-process through the command line; the hostile files (an alias bomb, deep
nesting, a 50 MB file) also run as subprocesses that must end quickly and small.
"""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest
from typer.testing import CliRunner

from ballbal.cli import app

GOOD = "name: good\nball: basketball\n"
CALIBRATION = """\
version: 1
world_frame: camera
image_size: [640, 480]
cameras:
  left:
    camera_matrix: [[800, 0, 320], [0, 800, 240], [0, 0, 1]]
    dist_coeffs: [0, 0, 0, 0, 0]
    cam_from_world: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]
"""


@dataclass(frozen=True)
class Case:
    """A command line (``{tmp}`` is the case's folder), the files it needs, a fragment of the
    one line expected on stderr and the exit code."""

    name: str
    args: tuple[str, ...]
    fragment: str
    code: int = 1
    files: dict[str, str | bytes] = field(default_factory=dict)


def design(text: str | bytes, fragment: str, name: str) -> Case:
    """``ballbal design`` of an experiment file holding ``text``."""
    return Case(name, ("design", "{tmp}/e.yaml", "--out", "{tmp}/out"), fragment,
                files={"e.yaml": text})


def trajectory(spec: str, fragment: str, name: str, extra: str = "") -> Case:
    return design(f"name: t\nball: basketball\n{extra}trajectory: {spec}\n", fragment, name)


def simulate_design(document: object, fragment: str, name: str) -> Case:
    """``ballbal simulate --design`` of a design file holding ``document`` (JSON or raw)."""
    text = document if isinstance(document, (str, bytes)) else json.dumps(document)
    return Case(name, ("simulate", "--design", "{tmp}/d.json", "--out", "{tmp}/out"), fragment,
                files={"d.json": text})


def marks(text: str | bytes, fragment: str, name: str) -> Case:
    """``ballbal train-ball`` with a marks file holding ``text``."""
    return Case(name, ("train-ball", "{tmp}/ball.yaml", "{tmp}/a.png", "--marks", "{tmp}/m.txt"),
                fragment, files={"ball.yaml": GOOD, "a.png": b"", "m.txt": text})


def calibration(text: str, fragment: str, name: str) -> Case:
    """``ballbal calibrate system`` of a calibration file holding ``text``."""
    return Case(name, ("calibrate", "system", "{tmp}/c.yaml", "{tmp}/o.csv", "--out",
                       "{tmp}/new.yaml"), fragment, files={"c.yaml": text, "o.csv": "u\n"})


def bomb(levels: int) -> str:
    """Each anchor a list of nine aliases of the one before: 9^levels values expanded."""
    lines = ["name: bomb", "a0: &a0 [x, x, x, x, x, x, x, x, x]"]
    lines += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 9)}]" for i in range(1, levels + 1)]
    return "\n".join(lines) + f"\nnoise: *a{levels}\n"


def nested(depth: int) -> str:
    return "name: deep\nnoise: " + "[" * depth + "]" * depth + "\n"


def design_document() -> dict:
    from ballbal.config import demo_experiment
    from ballbal.control.design import design_experiment

    return design_experiment(demo_experiment()).to_dict()


DESIGN = design_document()


def edited(**changes: object) -> dict:
    return {**DESIGN, **changes}


CASES = [
    # --- the YAML itself ---------------------------------------------------------------------
    design("name: x\nnoise: {ball_std: 0.01}\nnoise: {ball_std: 0.02}\n",
           "e.yaml: noise: line 3: duplicate key (first on line 2)", "duplicate-top-key"),
    design("name: x\nnoise:\n  ball_std: 0.01\n  ball_std: 0.02\n",
           "noise.ball_std: line 4: duplicate key (first on line 3)", "duplicate-nested-key"),
    design("name: x\nname: y\n", "name: line 2: duplicate key (first on line 1)", "duplicate-name"),
    design("name: x\ntrajectory:\n  ball:\n  - {kind: circle, radius: 0.1, radius: 0.1, period: 5}\n",
           "trajectory.ball[0].radius: line 4: duplicate key", "duplicate-key-in-a-list"),
    design(bomb(9), "expands to more than 100000 values", "alias-bomb"),
    design("name: x\na: &a [1, *a]\n", "a[1]: line 2: the alias *a lies inside the node it names",
           "recursive-alias"),
    design("name: x\nnoise: *nowhere\n", "found undefined alias", "undefined-alias"),
    design(nested(5000), "nested deeper than 32 levels", "deep-nesting"),
    design(nested(33), "nested deeper than 32 levels", "just-too-deep"),
    design("name: x\nball: {radius: 0.1\n", "YAML syntax error at line 3, column 1", "unclosed-brace"),
    design("name: 'x\n", "YAML syntax error", "unclosed-quote"),
    design("name: x\n\tball: basketball\n", "YAML syntax error at line 2", "tab-indent"),
    design("name: x\n  ball: basketball\n", "YAML syntax error at line 2", "bad-indent"),
    design("", "the file is empty", "empty-file"),
    design("# only a comment\n", "the file is empty", "only-a-comment"),
    design("- name: x\n", "expected a mapping of sections", "a-list"),
    design("just words\n", "expected a mapping of sections", "a-scalar"),
    design("name: x\ndescription: 2020-02-30\n", "a value cannot be read: day is out of range",
           "impossible-date"),
    design("name: x\nsimulation: {seed: " + "9" * 5000 + "}\n", "a value cannot be read",
           "integer-of-5000-digits"),
    design("name: x\nnoise: !!python/object:os.system {}\n", "could not determine a constructor",
           "python-tag"),
    design("name: x\nnoise: !custom {}\n", "could not determine a constructor", "unknown-tag"),
    design("name: x\nball: !!binary 'not base64!'\n", "YAML syntax error", "bad-binary"),
    design(b"name: x\ndescription: \xff\xfe\n", "not UTF-8 text (byte 0xff at offset 21)",
           "not-utf8"),
    design("name: x\ndescription: a\x00b\n", "YAML syntax error", "nul-character"),
    design("name: x\n" + "#" * 70_000 + "\n", "the file is too large (68 KiB)", "too-large"),
    design("name: x\n[1, 2]: 3\n", "found unhashable key", "list-as-key"),
    # --- experiment values ---------------------------------------------------------------------
    design("name: x\nsimulation: {duration: 1.0e+400}\n", "simulation.duration: expected a finite",
           "infinite-duration"),
    design("name: x\nnoise: {ball_std: " + "9" * 400 + "}\n", "noise.ball_std: expected a finite",
           "integer-beyond-float"),
    design("name: x\ncontroller: {rate_hz: -50}\n", "controller.rate_hz: must be > 0",
           "negative-rate"),
    design("name: x\nnoise: [1, 2]\n", "noise: expected a mapping", "section-as-list"),
    design("name: x\ndelay: {ball_frames: true}\n", "delay.ball_frames: expected an integer",
           "bool-as-integer"),
    design("name: x\nball: {radius: 0.1, mass: 1, inertia: 0.001, extra: 1}\n",
           "ball.extra: unknown key", "unknown-ball-key"),
    design("name: x\nplate: {half_size: 0.1}\n", "plate.half_size: 0.1 m is smaller than the "
           "ball's radius 0.122 m", "plate-smaller-than-ball"),
    design("name: x\ninitial: {x_B: 0.3}\n", "initial.x_B: 0.3 m is off the plate",
           "initial-ball-off-the-plate"),
    design("name: x\ninitial: {y_B: -0.4}\n", "initial.y_B: -0.4 m is off the plate",
           "initial-ball-off-the-plate-y"),
    design("name: with/slash\n", "name: expected a name without spaces or slashes", "slash-name"),
    # --- trajectories: on their own coordinates, on the plate ----------------------------------
    trajectory("{ball: [{kind: circle, radius: 0.2, period: 10}]}",
               "trajectory.ball[0]: reaches 0.2 m from the plate's centre; with the ball's "
               "radius 0.122 m", "circle-larger-than-the-plate"),
    trajectory("{ball: [{kind: circle, radius: 0.1, period: 10, centre: [0.1, 0]}]}",
               "trajectory.ball[0]: reaches 0.2 m", "circle-off-centre"),
    trajectory("{ball: [{kind: heart, size: 0.5, period: 20}]}", "trajectory.ball[0]: reaches",
               "heart-larger-than-the-plate"),
    trajectory("{ball: [{kind: rectangle, width: 0.5, height: 0.2, speed: 0.1}]}",
               "trajectory.ball[0]: reaches 0.25 m", "rectangle-wider-than-the-plate"),
    trajectory("{ball: [{kind: step, coordinate: x_B, steps: [[1.0, 0.25]]}]}",
               "trajectory.ball[0].steps[0]: the set-point x_B = 0.25 m is off the plate",
               "set-point-off-the-plate"),
    trajectory("{ball: [{kind: step, coordinate: y_B, steps: [[1.0, 0.1], [2.0, -0.2]]}]}",
               "trajectory.ball[0].steps[1]: the set-point y_B = -0.2 m", "second-set-point-off"),
    trajectory("{ball: [{kind: step, coordinate: x_B, initial: 0.29}]}",
               "trajectory.ball[0].initial: the set-point x_B = 0.29 m", "initial-set-point-off"),
    trajectory("{ball: [{kind: circle, radius: 0.1, period: 10}, {kind: step, coordinate: x_B, "
               "steps: [[1.0, 0.1]]}]}", "trajectory.ball: the sum of the references reaches",
               "sum-of-references-off-the-plate"),
    trajectory("{ball: [{kind: circle, radius: 0.1, period: 10}]}",
               "trajectory.ball[0]: reaches 0.1 m", "circle-too-large-for-a-small-plate",
               extra="plate: {half_size: 0.2}\n"),
    trajectory("{plate: [{kind: step, coordinate: x_B, steps: [[1.0, 0.1]]}]}",
               "trajectory.plate[0].coordinate: x_B is not a plate coordinate; a plate "
               "trajectory drives x_P, y_P, z_P, alpha_x, alpha_y", "plate-step-on-the-ball"),
    trajectory("{plate: [{kind: circle, radius: 0.05, period: 10, coordinates: [x_B, y_B]}]}",
               "trajectory.plate[0].coordinates: x_B, y_B is not a plate coordinate",
               "plate-circle-on-the-ball"),
    trajectory("{ball: [{kind: step, coordinate: alpha_x, steps: [[1.0, 0.1]]}]}",
               "trajectory.ball[0].coordinate: alpha_x is not a ball coordinate; a ball "
               "trajectory drives x_B, y_B", "ball-step-on-the-plate"),
    trajectory("{ball: [{kind: circle, radius: 0.05, period: 10, coordinates: [x_P, y_P]}]}",
               "trajectory.ball[0].coordinates: x_P, y_P is not a ball coordinate",
               "ball-circle-on-the-plate"),
    trajectory("{ball: [{kind: step, coordinate: z_B, steps: [[1.0, 0.1]]}]}",
               "trajectory.ball[0].coordinate: unknown coordinate 'z_B'", "unknown-coordinate"),
    trajectory("{ball: [{kind: step, coordinate: x_B, steps: [[2.0, 0.1], [1.0, 0.0]]}]}",
               "trajectory.ball[0].steps: times must increase", "steps-back-in-time"),
    trajectory("{ball: {kind: circle}}", "trajectory.ball[0].radius: missing (required)",
               "circle-without-radius"),
    trajectory("[circle]", "trajectory: expected a mapping", "trajectory-as-list"),
    # --- design files ---------------------------------------------------------------------------
    simulate_design("{not json", "d.json: not a design file: Expecting property name",
                    "design-not-json"),
    simulate_design("[1, 2]", "not a design file (expected a JSON object)", "design-a-list"),
    simulate_design("[" * 60_000 + "]" * 4000, "d.json: not a design file: nested too deeply", "design-nested-too-deeply"),
    simulate_design(" " * 70_000 + "{}", "the file is too large", "design-too-large"),
    simulate_design({k: v for k, v in DESIGN.items() if k != "gain"}, "d.json: gain: missing",
                    "design-without-gain"),
    simulate_design(edited(gain=[[1.0, 2.0]]), "d.json: gain: expected shape (5, 19|20)",
                    "design-gain-shape"),
    simulate_design(edited(sample_time_s=-0.02), "d.json: sample_time_s: must be a finite "
                    "period > 0 s", "design-negative-period"),
    simulate_design(edited(kind="hybrid"), "d.json: kind: 'hybrid' is not one of discrete, "
                    "continuous", "design-kind"),
    simulate_design(edited(ball={**DESIGN["ball"], "radius": -1}), "d.json: ball.radius: must "
                    "be a number > 0", "design-ball-radius"),
    simulate_design(edited(poles=[[1.0]]), "d.json: poles: must be a list of [real, imaginary] pairs", "design-poles-not-pairs"),
    simulate_design(edited(format="something else"), "d.json: format: expected",
                    "design-format"),
    simulate_design(edited(experiment_hash="0123456789abcdef"), "made for another experiment",
                    "design-for-another-experiment"),
    # --- marks files ----------------------------------------------------------------------------
    marks("12,34\n", "m.txt: line 1: mark '12,34' must be 'x,y,r' in pixels", "mark-two-numbers"),
    marks("# x,y,r\n10,10,5\nnan,1,2\n", "m.txt: line 3: mark 'nan,1,2' must be three finite",
          "mark-nan"),
    marks("10,10,-5\n", "m.txt: line 1: mark '10,10,-5': the radius must be > 0",
          "mark-negative-radius"),
    marks("# nothing\n\n", "m.txt: no marks in the file", "marks-empty"),
    marks(b"10,10,5 \xe9\n", "m.txt: not UTF-8 text", "marks-not-utf8"),
    marks("1,1,1\n" * 20_000, "m.txt: the file is too large", "marks-too-large"),
    # --- calibration files ----------------------------------------------------------------------
    calibration(CALIBRATION.replace("version: 1", "version: true"),
                "c.yaml: version: True is not supported", "calibration-version-bool"),
    calibration(CALIBRATION.replace("[640, 480]", "[640, 1000000000]"),
                "c.yaml: image_size: [640.0, 1000000000.0]: must be two whole numbers",
                "calibration-image-size"),
    calibration(CALIBRATION.replace("[0, 800, 240]", "[0, 800, 2400]"),
                "cameras.left.camera_matrix: the principal point (320, 2400) px lies outside "
                "the 640x480 image", "calibration-principal-point"),
    calibration(CALIBRATION.replace("[0, 0, 0, 0, 0]", "[0, 0, 0, 0, yes]"),
                "cameras.left.dist_coeffs: must be numbers of shape (5,), not text or true/false",
                "calibration-bool-number"),
    calibration(CALIBRATION.replace("  left:\n", "  left:\n    dist_coeffs: [0, 0, 0, 0, 0]\n"),
                "cameras.left.dist_coeffs: line 8: duplicate key (first on line 6)",
                "calibration-duplicate-key"),
    calibration(CALIBRATION, "cameras: a stereo rig needs cameras 'left' and 'right'",
                "calibration-one-camera"),
    # --- options and arguments (usage: exit 2) -------------------------------------------------
    Case("runs-zero", ("batch", "{tmp}/e.yaml", "--runs", "0"), "error: --runs: ", 2,
         {"e.yaml": GOOD}),
    Case("runs-not-a-number", ("batch", "{tmp}/e.yaml", "--runs", "many"), "--runs: ", 2,
         {"e.yaml": GOOD}),
    Case("workers-too-many", ("batch", "{tmp}/e.yaml", "--workers", "1000"), "--workers: ", 2,
         {"e.yaml": GOOD}),
    Case("missing-experiment-file", ("design", "{tmp}/absent.yaml"),
         "error: EXPERIMENT: file '", 2),
    Case("experiment-is-a-directory", ("design", "{tmp}"), "is a directory", 2),
    Case("design-file-is-a-directory", ("simulate", "--design", "{tmp}"),
         "error: --design: file '", 2),
    Case("batch-without-experiment", ("batch",), "error: EXPERIMENT: missing (required)", 2),
    Case("unknown-option", ("design", "--colour", "red"), "error: no such option: --colour", 2),
    Case("unknown-command", ("desing",), "error: no such command desing", 2),
    Case("option-without-value", ("design", "--ball"), "error: option --ball requires an "
         "argument", 2),
    Case("identify-without-run", ("identify",), "error: RUN_DIR: missing (required)", 2),
    # --- options and arguments the commands check (exit 1) ------------------------------------
    Case("out-is-a-file", ("design", "--out", "{tmp}/taken"), "--out: ", 1, {"taken": "x"}),
    Case("out-under-a-file", ("simulate", "--out", "{tmp}/taken/runs"),
         "--out: {tmp}/taken/runs cannot be created: {tmp}/taken is a file", 1, {"taken": "x"}),
    Case("out-experiment-folder-is-a-file", ("design", "{tmp}/e.yaml", "--out", "{tmp}"),
         "--out: {tmp}/good is a file", 1, {"e.yaml": GOOD, "good": "x"}),
    Case("batch-out-is-a-file", ("batch", "{tmp}/e.yaml", "--out", "{tmp}/taken"),
         "--out: {tmp}/taken is a file", 1, {"e.yaml": GOOD, "taken": "x"}),
    *(Case(f"sweep-{name}", ("sweep", "{tmp}/e.yaml", *(a for s in sets for a in ("--set", s)),
                              "--out", "{tmp}/out"), fragment, 1, {"e.yaml": GOOD})
      for name, sets, fragment in (
          ("unknown-key", ("ball.mas=1,2",), "--set ball.mas=1: {tmp}/e.yaml: ball.mas: "),
          ("unknown-section", ("balls.mass=1,2",), "--set balls.mass=1: the experiment has "
                                                   "no key 'balls'; keys there: name, "),
          ("bad-value", ("ball.mass=1,-1",), "--set ball.mass=-1: {tmp}/e.yaml: ball.mass: "),
          ("list-index", ("disturbances.pushes.0.dv.0=0.1,0.2",),
           "disturbances.pushes is an empty list"),
          ("not-values", ("ball.mass",), "--set ball.mass: expected KEY=VALUES"),
          ("linspace-count", ("ball.mass=1:2:x",), "a:b:n needs a whole number of values"),
          ("range-without-sample", ("ball.mass=1~2",), "a range a~b is drawn from in a random "
                                                      "sample only"),
          ("twice", ("ball.mass=1,2", "ball=gymnastic"), "--set ball: swept twice"))),
    Case("sweep-without-set", ("sweep", "{tmp}/e.yaml"), "error: --set: missing (required)", 2,
         {"e.yaml": GOOD}),
    *(Case(f"tune-{name}", ("tune", "{tmp}/e.yaml", "--objective", "rms_error_m", *args,
                             "--out", "{tmp}/out"), fragment, 1, {"e.yaml": GOOD})
      for name, args, fragment in (
          ("unknown-key", ("--search", "controller.q.xB=1:9"),
           "--search controller.q.xB=1:9: the experiment has no key 'controller.q.xB'"),
          ("reversed-range", ("--search", "controller.q.x_B=9:1:log"),
           "--search controller.q.x_B=9:1:log: the range needs LOW < HIGH, got 9:1"),
          ("log-from-zero", ("--search", "controller.r.r_x_P=0:1:log"), "a log range needs "
                                                                       "LOW > 0, got 0"),
          ("bad-end", ("--search", "ball.mass=0.5:-2"), "the range needs LOW < HIGH"),
          ("invalid-end", ("--search", "ball.radius=-0.1:0.2"),
           "--search ball.radius=-0.1: {tmp}/e.yaml: ball.radius: "),
          ("bad-metric", ("--bound", "tilt<=0.1"), "--bound tilt<=0.1: 'tilt' is not a "
                                                  "metric; allowed: settling_time_s, "),
          ("bad-bound", ("--bound", "max_tilt_rad<0.1"), "expected METRIC<=VALUE"),
          ("bad-aggregate", ("--aggregate", "median"), "--aggregate median: allowed: mean, "
                                                       "max, p90"),
          ("set-two-values", ("--set", "ball.mass=0.8,1.0"), "--set ball.mass: tune takes one "
                                                             "value per key"))),
    Case("tune-bad-objective", ("tune", "{tmp}/e.yaml", "--objective", "recovery"),
         "error: --objective recovery: 'recovery' is not a metric; allowed: ", 1,
         {"e.yaml": GOOD}),
    Case("tune-without-objective", ("tune", "{tmp}/e.yaml"),
         "error: --objective: missing (required)", 2, {"e.yaml": GOOD}),
    Case("calibrate-out-is-a-directory",
         ("calibrate", "intrinsics", "{tmp}/a.png", "--square-size", "0.025", "--out", "{tmp}"),
         "--out: {tmp} is a directory, expected a file name", 1, {"a.png": b""}),
    Case("calibrate-out-under-a-file",
         ("calibrate", "system", "{tmp}/c.yaml", "{tmp}/o.csv", "--out", "{tmp}/taken/c.yaml"),
         "--out: {tmp}/taken/c.yaml cannot be created: {tmp}/taken is a file", 1,
         {"c.yaml": CALIBRATION, "o.csv": "u\n", "taken": "x"}),
    Case("run-out-is-a-file", ("run", "--out", "{tmp}/taken", "--duration", "1"),
         "--out: {tmp}/taken is a file", 1, {"taken": "x"}),
    Case("file-and-ball", ("design", "{tmp}/e.yaml", "--ball", "gymnastic"), "not both", 1,
         {"e.yaml": GOOD}),
    Case("unknown-ball", ("design", "--ball", "football", "--out", "{tmp}"),
         "no ball preset 'football'", 1),
    Case("identify-no-run-dir", ("identify", "{tmp}/absent"), "no such run directory", 1),
    Case("identify-max-delay", ("identify", "{tmp}", "--max-delay", "0"), "--max-delay: 0.0 s",
         1),
    Case("mark-option", ("train-ball", "{tmp}/ball.yaml", "{tmp}/a.png", "--mark", "1,2,inf"),
         "--mark: mark '1,2,inf' must be three finite numbers", 1,
         {"ball.yaml": GOOD, "a.png": b""}),
]


def _write(tmp_path: Path, files: dict[str, str | bytes]) -> None:
    for name, content in files.items():
        path = tmp_path / name
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content)


def _stderr_lines(text: str) -> list[str]:
    return [line for line in text.splitlines() if line.strip()]


@pytest.mark.parametrize("case", CASES, ids=[case.name for case in CASES])
def test_a_bad_input_is_one_line_and_its_exit_code(tmp_path, case):
    _write(tmp_path, case.files)
    args = [arg.replace("{tmp}", str(tmp_path)) for arg in case.args]
    result = CliRunner().invoke(app, args)
    lines = _stderr_lines(result.stderr)
    assert isinstance(result.exception, SystemExit), result.exception  # not a traceback
    assert result.exit_code == case.code, result.stderr
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: "), lines[0]
    assert case.fragment.replace("{tmp}", str(tmp_path)) in lines[0]
    assert not (tmp_path / "out").exists()  # refused before any work


def test_there_are_many_cases_and_every_name_is_unique():
    assert len(CASES) >= 60
    assert len({case.name for case in CASES}) == len(CASES)


# --- hostile files as processes: quick and small -----------------------------------------------

MAX_RSS_BYTES = 200 * 1024**2


#: Runs a command and reports its exit code, stderr, wall and CPU time (s) and peak memory (kB):
#: a process of its own, so that its children's usage is this command's alone.
MEASURE = """
import json, resource, subprocess, sys, time
start = time.perf_counter()
process = subprocess.run(sys.argv[1:], capture_output=True, text=True, timeout=120)
usage = resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({"code": process.returncode, "stderr": process.stderr,
                  "elapsed_s": time.perf_counter() - start,
                  "cpu_s": usage.ru_utime + usage.ru_stime, "rss_kb": usage.ru_maxrss}))
"""


def _run(*args: str) -> dict:
    """``ballbal ARGS`` measured (see ``MEASURE``)."""
    output = subprocess.run([sys.executable, "-c", MEASURE, sys.executable, "-m", "ballbal",
                             *args], capture_output=True, text=True, timeout=180, check=True)
    return json.loads(output.stdout)


def startup() -> dict:
    """``ballbal --help`` measured now: the yardstick when the machine is loaded."""
    measured = _run("--help")
    assert measured["code"] == 0
    return measured


HOSTILE = {  # name: (the file's text, made when the test runs; the expected fragment)
    "alias-bomb": (lambda: bomb(10), "expands to more than 100000 values"),
    "nesting-60000-deep": (lambda: nested(60_000)[:60_000], "nested deeper than 32 levels"),
    "file-of-50-MB": (lambda: "name: x\n" + "noise: {ball_std: 0.01}\n" * 2_100_000,
                      "the file is too large (48.1 MiB)"),
}


@pytest.mark.parametrize("name", HOSTILE)
def test_a_hostile_file_ends_quickly_in_one_line(tmp_path, name):
    text, fragment = HOSTILE[name]
    path = tmp_path / "hostile.yaml"
    path.write_text(text())
    yardstick = startup()
    measured = _run("design", str(path), "--out", str(tmp_path / "out"))
    assert measured["code"] == 1, measured["stderr"]
    lines = _stderr_lines(measured["stderr"])
    assert len(lines) == 1 and fragment in lines[0], measured["stderr"]
    assert measured["rss_kb"] * 1024 < MAX_RSS_BYTES, measured
    # within 2 s, or (on a loaded machine) within twice the start-up or hardly more CPU than it
    assert (measured["elapsed_s"] < max(2.0, 2.0 * yardstick["elapsed_s"])
            or measured["cpu_s"] < yardstick["cpu_s"] + 1.0), (measured, yardstick)


def test_an_output_file_that_is_a_directory_or_under_a_file_is_refused(tmp_path):
    from ballbal.cli_common import check_out_file
    from ballbal.errors import UserError

    (tmp_path / "taken").write_text("x")
    check_out_file(tmp_path / "new" / "calibration.yaml")  # may be created
    with pytest.raises(UserError, match=r"^--out: .* is a directory, expected a file name$"):
        check_out_file(tmp_path)
    with pytest.raises(UserError, match=r"calibration.yaml cannot be created: .*taken is a file$"):
        check_out_file(tmp_path / "taken" / "calibration.yaml")
