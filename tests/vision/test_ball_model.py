"""The ball colour model: learned from rendered marked images, brightness-proof, strict files, CLI."""

from __future__ import annotations


import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from ballbal.cli import app
from ballbal.cli_vision_ball import circle_through
from ballbal.report import mark_ball
from ballbal.errors import ConfigError
from ballbal.vision.ball_model import (
    colour_model_path,
    fit_colour_model,
    load_colour_model,
    save_colour_model,
    separation_report,
)
from ballbal.vision.render import (
    BallScene,
    SceneLook,
    clutter_texture,
    default_virtual_stereo_rig,
)
from ballbal.vision.scene_samples import marked_views
from ballbal.packaged import BALLS_DIR

RADIUS = 0.122


@pytest.fixture(scope="module")
def marked():
    """Four rendered BGR views (demosaiced Bayer) with the ball's circle, brightness 0.7..1.3."""
    camera = default_virtual_stereo_rig()[0]
    look = SceneLook()
    scene = BallScene(camera, look, clutter_texture(look, np.random.default_rng(1)),
                      np.random.default_rng(2))
    raws, marks = marked_views([scene], np.random.default_rng(3), 4, RADIUS)
    return [cv2.cvtColor(raw, cv2.COLOR_BayerRGGB2BGR) for raw in raws], marks


def test_model_separates_ball_from_background(marked):
    model = fit_colour_model(*marked)
    report = separation_report(model, *marked)
    assert report.auc > 0.999
    assert report.true_positive_rate > 0.97
    assert report.false_positive_rate < 1e-3
    assert any("ROC AUC" in line for line in report.lines())


def test_brightness_does_not_change_membership(marked):
    model = fit_colour_model(*marked)
    orange = np.array(SceneLook().ball_bgr) * 160.0
    for factor in (0.5, 0.7, 1.0, 1.3):
        assert model.membership(orange * factor) > 0.9
    assert model.membership(np.array([120.0, 120.0, 120.0])) < 0.01  # the gray plate
    assert model.membership(orange * 0.02) < 1e-12  # too dark to have a colour


def test_lookup_table_matches_the_model(marked):
    model = fit_colour_model(*marked)
    image = marked[0][0]
    direct = 255.0 * model.membership(image.astype(float))
    # bins of 4 DN: the table is the model at bin centres
    assert np.mean(np.abs(model.probability_map(image) - direct) > 60) < 0.01


def test_bayer_cells_score_like_their_colour(marked):
    model = fit_colour_model(*marked)
    rng = np.random.default_rng(4)
    raw = rng.integers(0, 256, (62, 90), dtype=np.uint8)
    b, g, r = (np.array(SceneLook().ball_bgr) * 160.0).astype(np.uint8)
    raw[10:40, 20:60] = np.tile([[r, g], [g, b]], (15, 20))  # ball-coloured RGGB cells
    green = ((raw[0::2, 1::2].astype(int) + raw[1::2, 0::2]) // 2).astype(np.uint8)
    cells = np.stack([raw[1::2, 1::2], green, raw[0::2, 0::2]], axis=-1)
    prob = model.probability_map_bayer(raw)
    assert prob.shape == (31, 45)
    np.testing.assert_array_equal(prob, model.probability_map(cells))
    assert prob[5:20, 10:30].min() > 200
    # an odd trailing row and column are left out; a view at an even offset is a region
    np.testing.assert_array_equal(model.probability_map_bayer(raw[:61, :89]), prob[:30, :44])
    np.testing.assert_array_equal(model.probability_map_bayer(raw[2:, 4:]), prob[1:, 2:])


def test_save_and_load_round_trip(tmp_path, marked):
    model = fit_colour_model(*marked)
    path = tmp_path / "ball.colour.yaml"
    save_colour_model(path, model, "ball", separation_report(model, *marked))
    loaded = load_colour_model(path)
    np.testing.assert_allclose(loaded.mean_rg, model.mean_rg)
    np.testing.assert_allclose(loaded.cov_rg, model.cov_rg)
    assert loaded.max_mahalanobis == pytest.approx(model.max_mahalanobis)


def test_shipped_basketball_model_loads():
    model = load_colour_model(BALLS_DIR / "basketball.colour.yaml")
    assert model.membership(np.array(SceneLook().ball_bgr) * 200.0) > 0.9


@pytest.mark.parametrize(
    ("edit", "match"),
    [
        (lambda t: t.replace("version: 1", "version: 7"), r"version: must be 1"),
        (lambda t: t.replace("max_mahalanobis:", "max_mahalanobi:"), r"max_mahalanobi: unknown key"),
        (lambda t: "\n".join(line for line in t.splitlines() if "min_intensity" not in line),
         r"min_intensity_dn: missing"),
        (lambda t: t.replace("mean_rg:\n-", "mean_rg:\n- x\n-"), r"mean_rg: must be"),
        (lambda t: "[1, 2", r"YAML syntax error at line 1"),
        (lambda t: t + t.splitlines()[-1] + "\n", r"duplicate key"),
        (lambda t: "- 1\n", r"must be a mapping"),
    ],
)
def test_bad_model_files_are_one_line_errors(tmp_path, marked, edit, match):
    path = tmp_path / "ball.colour.yaml"
    save_colour_model(path, fit_colour_model(*marked), "ball")
    path.write_text(edit(path.read_text()))
    with pytest.raises(ConfigError, match=match) as info:
        load_colour_model(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_non_positive_definite_covariance_rejected(tmp_path, marked):
    path = tmp_path / "ball.colour.yaml"
    save_colour_model(path, fit_colour_model(*marked), "ball")
    text = path.read_text()
    start = text.index("cov_rg:")
    end = text.index("max_mahalanobis:")
    path.write_text(text[:start] + "cov_rg: [[1, 2], [2, 1]]\n" + text[end:])
    with pytest.raises(ConfigError, match="cov_rg: must be symmetric positive definite"):
        load_colour_model(path)


# --- ballbal train-ball ----------------------------------------------------------------------


@pytest.fixture()
def training_files(tmp_path, marked):
    images, marks = marked
    paths = []
    for i, image in enumerate(images[:2]):
        paths.append(tmp_path / f"view{i}.png")
        cv2.imwrite(str(paths[-1]), image)
    preset = tmp_path / "ball.yaml"
    preset.write_text("name: ball\nradius: 0.122\n")
    mark_args = [f"{x:.1f},{y:.1f},{r:.1f}" for x, y, r in marks[:2]]
    return preset, paths, mark_args


def _run(args):
    return CliRunner().invoke(app, ["train-ball", *[str(a) for a in args]])


def test_train_ball_writes_the_model_beside_the_preset(training_files):
    preset, paths, marks = training_files
    result = _run([preset, *paths, "--mark", marks[0], "--mark", marks[1]])
    assert result.exit_code == 0, result.output
    assert "ROC AUC" in result.output
    assert load_colour_model(colour_model_path(preset)).max_mahalanobis > 0
    assert colour_model_path(preset).name == "ball.colour.yaml"


def test_train_ball_reads_a_marks_file(training_files, tmp_path):
    preset, paths, marks = training_files
    marks_file = tmp_path / "marks.txt"
    marks_file.write_text("# x,y,r\n" + "\n".join(marks) + "\n")
    assert _run([preset, *paths, "--marks", marks_file]).exit_code == 0


@pytest.mark.parametrize(
    ("case", "match"),
    [
        ("mismatch", "2 images but 1 marks"),
        ("no_marks", "no marks and no display (DISPLAY and WAYLAND_DISPLAY are not set)"),
        ("bad_mark", "must be 'x,y,r'"),
        ("unreadable", "cannot read as an image"),
        ("outside", "lies outside the 659x493 image"),
        ("gray", "not a colour image"),
    ],
)
def test_train_ball_user_errors_are_one_line(training_files, tmp_path, monkeypatch, case, match):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    preset, paths, marks = training_files
    args = [preset, *paths, "--mark", marks[0], "--mark", marks[1]]
    if case == "mismatch":
        args = [preset, *paths, "--mark", marks[0]]
    elif case == "no_marks":
        args = [preset, *paths]
    elif case == "bad_mark":
        args = [preset, *paths, "--mark", "12,34", "--mark", marks[1]]
    elif case == "unreadable":
        paths[0].write_text("not an image")
    elif case == "outside":
        args = [preset, *paths, "--mark", "900,10,20", "--mark", marks[1]]
    elif case == "gray":
        cv2.imwrite(str(paths[0]), np.zeros((493, 659), np.uint8))
    result = _run(args)
    assert result.exit_code == 1
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and match in lines[0], result.output
    assert "Traceback" not in result.output


def test_circle_through_clicked_points():
    phi = np.array([0.3, 1.9, 4.0])
    points = np.column_stack([120.0 + 35.0 * np.cos(phi), 80.0 + 35.0 * np.sin(phi)])
    np.testing.assert_allclose(circle_through(points), (120.0, 80.0, 35.0))
    phi = np.linspace(0.0, 5.0, 12)
    noisy = np.column_stack([200 + 50 * np.cos(phi), 150 + 50 * np.sin(phi)])
    noisy += np.random.default_rng(0).normal(0.0, 0.5, noisy.shape)
    np.testing.assert_allclose(circle_through(noisy), (200.0, 150.0, 50.0), atol=0.6)
    with pytest.raises(ValueError, match="3 or more points, got 2"):
        circle_through(points[:2])
    with pytest.raises(ValueError, match="on a line"):
        circle_through([[0, 0], [1, 1], [2, 2]])


def _outline(mark, n=8):
    x, y, r = (float(v) for v in mark.split(","))
    phi = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    return np.column_stack([x + r * np.cos(phi), y + r * np.sin(phi)])


def test_train_ball_marks_by_mouse_where_a_display_exists(training_files, monkeypatch):
    preset, paths, marks = training_files
    shown = []

    def fake_clicks(images, names):
        shown.extend(names)
        return [_outline(m) for m in marks]

    monkeypatch.setattr(mark_ball, "no_display_reason", lambda: None)
    monkeypatch.setattr(mark_ball, "click_outlines", fake_clicks)
    result = _run([preset, *paths])
    assert result.exit_code == 0, result.output
    assert shown == [str(p) for p in paths]
    assert "marks (for --marks FILE next time):" in result.output
    assert f"{marks[0]}  # {paths[0]}" in result.output
    clicked = load_colour_model(colour_model_path(preset))
    assert _run([preset, *paths, "--mark", marks[0], "--mark", marks[1]]).exit_code == 0
    typed = load_colour_model(colour_model_path(preset))
    np.testing.assert_allclose(clicked.mean_rg, typed.mean_rg, atol=1e-4)


@pytest.mark.parametrize(("clicks", "match"), [
    (None, "matplotlib has no interactive backend"),
    ([np.zeros((2, 2))] * 2, "view0.png: marking the ball's outline: a circle needs 3 or more"),
])
def test_mouse_marking_failures_are_one_line(training_files, monkeypatch, clicks, match):
    preset, paths, _ = training_files
    monkeypatch.setattr(mark_ball, "no_display_reason", lambda: None)
    monkeypatch.setattr(mark_ball, "click_outlines", lambda images, names: clicks)
    result = _run([preset, *paths])
    assert result.exit_code == 1
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and match in lines[0], result.output


def test_no_window_without_an_interactive_backend(monkeypatch):
    import matplotlib.pyplot as plt

    plt.switch_backend("agg")
    assert mark_ball.click_outlines([np.zeros((4, 4, 3), np.uint8)], ["x"]) is None
    monkeypatch.setattr("sys.platform", "linux")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert "DISPLAY" in mark_ball.no_display_reason()
    monkeypatch.setenv("DISPLAY", ":0")
    assert mark_ball.no_display_reason() is None
