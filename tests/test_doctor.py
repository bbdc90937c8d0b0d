"""`ballbal doctor`: each check against what it would find (the simulated KRC on 127.0.0.1,
folders of images, calibration files, made-up host limits), and the command around them."""

from __future__ import annotations

import hashlib
import os
import socket
import threading
from datetime import datetime, timezone

import cv2
import numpy as np
import pytest
import yaml
from typer.testing import CliRunner

from ballbal import cli_doctor
from ballbal.cli import app
from ballbal import doctor as dr
from ballbal.packaged import VIRTUAL_RIG_CALIBRATION
from ballbal.robot.krc_runner import run_krc
from ballbal.robot.krc_sim import KrcConfig, KrcSimulator
from ballbal.robot.transport import UdpTransport
from ballbal.vision import sources as src

LOOPBACK = "127.0.0.1"
NOW = datetime(2026, 12, 21, tzinfo=timezone.utc)
GENEROUS = 20.0  # s: a bound for a busy host, never expected to be reached


# --- the FRI link, against the simulated KRC -----------------------------------------------------

@pytest.fixture()
def client_socket():
    check, sock = dr.open_fri_port(LOOPBACK, 0)
    assert check.verdict == dr.OK and sock is not None
    yield sock
    sock.close()


def _krc_sending_to(port: int, **robot) -> tuple[threading.Thread, UdpTransport]:
    """The simulated KRC in a thread, sending to ``LOOPBACK:port`` for 0.2 s."""
    simulator = KrcSimulator(KrcConfig())
    if robot:
        simulator.set_robot(**robot)
    transport = UdpTransport((LOOPBACK, 0), peer=(LOOPBACK, port), reply_to_sender=False)
    thread = threading.Thread(target=run_krc, args=(simulator, transport, 0.2),
                              kwargs={"gc_freeze": False}, daemon=True)
    thread.start()
    return thread, transport


def _heard_from_krc(sock, krc_host=LOOPBACK, timeout=GENEROUS, **robot):
    thread, transport = _krc_sending_to(sock.getsockname()[1], **robot)
    krc = transport.local_address
    try:
        heard = dr.listen_for_krc(sock, krc_host, timeout)
    finally:
        thread.join(GENEROUS)
        transport.close()
    return heard, krc


def by_name(checks):
    return {check.name: check for check in checks}


def test_the_simulated_krcs_packet_is_decoded_and_judged(client_socket):
    heard, krc = _heard_from_krc(client_socket)
    checks = by_name(dr.krc_checks(heard, LOOPBACK, None, "client", 2.0))
    packet, state, robot = checks["fri packet"], checks["fri state"], checks["robot"]
    assert packet.verdict == dr.OK, packet
    assert f"from {krc[0]}:{krc[1]}" in packet.found
    assert "FRI 1.0" in packet.found and "0x2006" in packet.found and "916 bytes" in packet.found
    assert "cycle 2 ms" in packet.found
    assert state.verdict == dr.OK and state.found.startswith("MON, quality ")
    assert state.found.split()[2] in ("UNACCEPTABLE", "BAD", "OK", "PERFECT")
    assert robot.verdict == dr.OK and "CART_IMP" in robot.found and "drives on" in robot.found


def test_a_krc_reporting_a_drive_error_fails_with_the_clients_reason(client_socket):
    heard, _ = _heard_from_krc(client_socket, drive_error=0x0004)
    robot = by_name(dr.krc_checks(heard, LOOPBACK, None, "client", 2.0))["robot"]
    assert robot.verdict == dr.FAIL
    assert "drive error 0x0004" in robot.found and "drives off" in robot.found
    assert "clear it on the KRC" in robot.fix


def test_a_krc_in_another_strategy_fails(client_socket):
    heard, _ = _heard_from_krc(client_socket, control=1)
    robot = by_name(dr.krc_checks(heard, LOOPBACK, None, "client", 2.0))["robot"]
    assert robot.verdict == dr.FAIL and "POSITION" in robot.found and "strategy = 20" in robot.fix


def test_packets_from_another_address_name_it(client_socket):
    heard, krc = _heard_from_krc(client_socket, krc_host="127.0.0.3", timeout=0.3)
    assert heard.data is None and heard.foreign == krc
    (check,) = dr.krc_checks(heard, "127.0.0.3", None, "client", 0.3)
    assert check.verdict == dr.FAIL and f"came from {krc[0]}:{krc[1]}" in check.found
    assert f"--krc-address {krc[0]}" in check.fix


def test_a_packet_from_another_krc_port_fails(client_socket):
    heard, krc = _heard_from_krc(client_socket)
    packet = by_name(dr.krc_checks(heard, LOOPBACK, krc[1] + 1, "client", 2.0))["fri packet"]
    assert packet.verdict == dr.FAIL and f"rig.fri.krc_port: {krc[1]}" in packet.fix


def test_no_krc_at_the_address_fails_after_the_timeout_naming_what_to_check():
    request = dr.DoctorRequest(LOOPBACK, 0, LOOPBACK, None, None, None, VIRTUAL_RIG_CALIBRATION,
                               50.0, krc_timeout=0.2)
    checks = by_name(dr.fri_checks(request))
    assert checks["fri port"].verdict == dr.OK and checks["fri route"].verdict == dr.OK
    missing = checks["fri packet"]
    assert missing.verdict == dr.FAIL and "within 0.2 s" in missing.found
    for what in ("--krc-address", "ping", "firewall", "FRIHOST", "friOpen"):
        assert what in missing.fix


def test_a_datagram_that_is_not_fri_1_fails_naming_its_size():
    heard = dr.Heard(b"\x00" * 120, (LOOPBACK, 30200))
    (check,) = dr.krc_checks(heard, LOOPBACK, None, "client", 2.0)
    assert check.verdict == dr.FAIL and "120-byte datagram" in check.found
    assert "FRI 2.x" in check.fix


def test_a_port_in_use_fails(client_socket):
    check, sock = dr.open_fri_port(LOOPBACK, client_socket.getsockname()[1])
    assert sock is None and check.verdict == dr.FAIL and "in use" in check.found


def test_a_client_address_not_of_this_host_fails():
    check, sock = dr.open_fri_port("192.0.2.99", 0)  # TEST-NET-1: no host's address
    assert sock is None and check.verdict == dr.FAIL and "not an address of this host" in check.found


def test_a_client_bound_where_the_krc_cannot_reach_it_fails():
    check = dr.fri_route_check("192.168.0.20", LOOPBACK, 49938, "192.168.0.10")
    assert check.verdict == dr.FAIL and "rig.fri.client_host: 192.168.0.10" in check.fix
    good = dr.fri_route_check("192.168.0.20", "192.168.0.10", 49938, "192.168.0.10")
    assert good.verdict == dr.OK and "FRIHOST=192.168.0.10" in good.found
    assert dr.fri_route_check("10.9.9.9", "0.0.0.0", 49938, None).verdict == dr.FAIL


# --- the cameras ---------------------------------------------------------------------------------

def _folder(path, n: int, rate_hz: float = 50.0, size=(6, 4)):
    """``n`` PNGs of ``size`` (width, height), capture times in their names at ``rate_hz``."""
    path.mkdir(parents=True)
    for k in range(n):
        cv2.imwrite(str(path / f"img_{k:04d}_t{k / rate_hz:.4f}.png"),
                    np.full(size[::-1], k, np.uint8))
    return str(path)


def test_image_folders_give_their_size_and_recorded_rate(tmp_path):
    checks, size = dr.camera_checks(_folder(tmp_path / "l", 5), _folder(tmp_path / "r", 5), 50.0)
    left, right = checks
    assert size == (6, 4)
    assert left.verdict == right.verdict == dr.OK
    assert "6x4" in left.found and "50.0 Hz (recorded)" in left.found


def test_a_folder_without_capture_times_replays_at_the_controllers_rate(tmp_path):
    left, right = (tmp_path / side for side in "lr")
    for folder in (left, right):
        folder.mkdir()
        for k in range(3):
            cv2.imwrite(str(folder / f"img_{k}.png"), np.zeros((4, 6), np.uint8))
    checks, size = dr.camera_checks(str(left), str(right), 50.0)
    assert size == (6, 4) and checks[0].verdict == dr.OK
    assert "3 images without capture times" in checks[0].found and "50 Hz" in checks[0].found


def test_a_measured_camera_rate_comes_from_the_frames_capture_times():
    class Camera:  # a 30 Hz device; the doctor reads it for one second of its clock
        def __init__(self):
            self.now = 0.0

        def clock(self):
            return self.now

        def read(self):
            self.now += 1 / 30
            return src.Frame(np.zeros((480, 640, 3), np.uint8), 5.0 + self.now, 0)

    camera = Camera()
    reading = dr.read_camera("left", "0", camera, 1.0, camera.clock)
    assert reading.size == (640, 480) and reading.rate_hz == pytest.approx(30.0)
    check = dr.camera_check(reading, 50.0)
    assert check.verdict == dr.WARN and "measured over" in check.found


def test_a_camera_off_the_controllers_rate_warns(tmp_path):
    checks, _ = dr.camera_checks(_folder(tmp_path / "l", 5, 25.0), _folder(tmp_path / "r", 5, 25.0),
                                 50.0)
    assert checks[0].verdict == dr.WARN and "25.0 Hz" in checks[0].found and "50 Hz" in checks[0].fix


def test_unequal_folders_fail(tmp_path):
    checks, size = dr.camera_checks(_folder(tmp_path / "l", 5), _folder(tmp_path / "r", 4), 50.0)
    (check,) = checks
    assert size is None and check.verdict == dr.FAIL and "5 images" in check.found
    assert "4" in check.found


def test_cameras_of_two_sizes_fail(tmp_path):
    checks, size = dr.camera_checks(_folder(tmp_path / "l", 3), _folder(tmp_path / "r", 3,
                                                                         size=(8, 4)), 50.0)
    assert size is None and checks[-1].verdict == dr.FAIL and "right 8x4" in checks[-1].found


def test_diagnose_runs_every_check_in_order(tmp_path):
    request = dr.DoctorRequest(LOOPBACK, 0, None, None, _folder(tmp_path / "l", 3),
                               _folder(tmp_path / "r", 3), VIRTUAL_RIG_CALIBRATION, 50.0)
    checks = dr.diagnose(request, NOW)
    assert [c.name for c in checks] == [
        "python", "dependencies", "real-time", "memory lock", "cpu governor", "compiled cache",
        "fri port", "camera left", "camera right", "calibration", "calibration size"]
    assert dr.failed(checks) and by_name(checks)["calibration size"].verdict == dr.FAIL


# --- the calibration -----------------------------------------------------------------------------

def test_the_virtual_rigs_calibration_is_named_and_refused_for_the_real_rig():
    (virtual,) = dr.calibration_checks(VIRTUAL_RIG_CALIBRATION, NOW, None, real_rig=False)
    assert virtual.verdict == dr.OK and "virtual rig's calibration" in virtual.found
    checks = by_name(dr.calibration_checks(VIRTUAL_RIG_CALIBRATION, NOW, (640, 480), True))
    assert checks["calibration"].verdict == dr.FAIL
    assert "calibrate system" in checks["calibration"].fix
    assert checks["calibration size"].verdict == dr.FAIL
    assert "659x493" in checks["calibration size"].found and "640x480" in checks["calibration size"].found


def _lab_calibration(tmp_path, **changes):
    doc = yaml.safe_load(VIRTUAL_RIG_CALIBRATION.read_text())
    doc["provenance"] = {"created_utc": "2026-11-30T12:00:00+00:00", "command": "calibrate system"}
    doc["errors"] = {"left_rms_px": 0.21, "right_rms_px": 0.25, "stereo_rms_px": 0.3,
                     "left_per_view_rms_px": [0.2, 9.0]}
    doc.update(changes)
    path = tmp_path / "lab.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def test_a_lab_calibration_reports_its_age_and_fit(tmp_path):
    checks = by_name(dr.calibration_checks(_lab_calibration(tmp_path), NOW, (659, 493), True))
    assert [c.verdict for c in checks.values()] == [dr.OK] * 4, checks
    assert "20 days ago" in checks["calibration age"].found
    assert "stereo 0.30 px" in checks["calibration fit"].found


def test_an_old_poor_calibration_in_the_cameras_frame(tmp_path):
    old = _lab_calibration(tmp_path, errors={"stereo_rms_px": 2.5},
                           provenance={"created_utc": "2026-01-02T00:00:00+00:00"})
    checks = by_name(dr.calibration_checks(old, NOW, None, True))
    assert checks["calibration age"].verdict == dr.WARN and "353 days" in checks["calibration age"].found
    assert checks["calibration fit"].verdict == dr.FAIL
    (frame,) = dr.calibration_checks(_lab_calibration(tmp_path, world_frame="camera"), NOW, None,
                                     True)
    assert frame.verdict == dr.FAIL and "calibrate system" in frame.fix


def test_a_broken_calibration_file_fails_with_its_one_line(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("version: 7\n")
    (check,) = dr.calibration_checks(path, NOW, None, False)
    assert check.verdict == dr.FAIL and str(path) in check.found


# --- the host ------------------------------------------------------------------------------------

def test_realtime_and_memory_lock_checks():
    nothing = dr.Privileges(False, 0, 0, 8 * 2**20)
    assert dr.realtime_check(nothing).verdict == dr.WARN
    assert "limits.conf" in dr.realtime_check(nothing).fix
    partial = dr.realtime_check(dr.Privileges(True, 15, 0, None))
    assert partial.verdict == dr.WARN and "(20)" in partial.found
    assert dr.realtime_check(dr.Privileges(True, 99, 0, None)).verdict == dr.OK
    assert dr.realtime_check(dr.Privileges(True, 0, 1 << 23, None)).verdict == dr.OK
    locked = dr.memory_lock_check(nothing)
    assert locked.verdict == dr.WARN and "8 MiB" in locked.found
    assert dr.memory_lock_check(dr.Privileges(True, 0, 1 << 14, 65536)).verdict == dr.OK


def test_the_cpu_governor(tmp_path):
    for cpu, governor in (("cpu0", "performance"), ("cpu1", "powersave")):
        (tmp_path / cpu / "cpufreq").mkdir(parents=True)
        (tmp_path / cpu / "cpufreq" / "scaling_governor").write_text(governor + "\n")
    governors = dr.read_governors(tmp_path)
    assert governors == {"cpu0": "performance", "cpu1": "powersave"}
    check = dr.governor_check(governors)
    assert check.verdict == dr.WARN and "powersave on 1 of 2" in check.found
    assert dr.governor_check({"cpu0": "performance"}).verdict == dr.OK
    absent = dr.governor_check(dr.read_governors(tmp_path / "none"))
    assert absent.verdict == dr.OK and "no cpufreq" in absent.found


def test_python_and_dependency_minimums():
    assert dr.python_check((3, 10, 4), ">=3.11").verdict == dr.FAIL
    assert dr.python_check((3, 12, 0), ">=3.11").verdict == dr.OK
    versions = {"numpy": "1.25.2", "opencv-python": "4.9.0", "scipy": "1.11.0rc1"}.get
    check = dr.dependencies_check(["numpy>=1.26", "opencv-python-headless>=4.8", "scipy>=1.11",
                                   "typer>=0.12", 'pytest>=8; extra == "test"'], versions)
    assert check.verdict == dr.FAIL
    assert check.found == "numpy 1.25.2 < 1.26; typer missing"
    assert dr.dependencies_check(None, versions).verdict == dr.WARN


def test_the_compiled_cache_counts_kernels_of_this_install(tmp_path):
    package, cache = tmp_path / "pkg", tmp_path / "cache"
    (package / "sim").mkdir(parents=True)
    source = package / "sim" / "kernel.py"
    source.write_text("def f(): pass\n")
    os.utime(source, (1000.0, 1000.0))
    cold = dr.compiled_cache_check(cache, package, "py311", True)
    assert cold.verdict == dr.WARN and "cold" in cold.found and "minute" in cold.fix
    folder = os.path.abspath(package / "sim")
    cached = cache / f"sim_{hashlib.sha1(folder.encode()).hexdigest()}"
    cached.mkdir(parents=True)
    index = cached / "kernel.f-1.py311.nbi"
    index.write_bytes(b"")
    os.utime(index, (2000.0, 2000.0))
    (cached / "kernel.f-1.py39.nbi").write_bytes(b"")  # another Python's
    warm = dr.compiled_cache_check(cache, package, "py311", True)
    assert warm.verdict == dr.OK and warm.found.startswith("1 kernels cached")
    os.utime(source, (3000.0, 3000.0))  # edited since
    stale = dr.compiled_cache_check(cache, package, "py311", False)
    assert stale.verdict == dr.WARN and "cold" in stale.found and "1 stale" in stale.found
    assert "your NUMBA_CACHE_DIR" in stale.found


def test_the_cache_looked_at_is_ballbals_own_before_any_kernel_module_is_imported(tmp_path):
    """A fresh ``doctor`` imports no kernel module before this check: the directory must still
    be the one ballbal names (it was ``.`` once, NUMBA_CACHE_DIR not being set yet)."""
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    out = subprocess.run([sys.executable, "-c", "from ballbal import doctor; "
                          "print(*doctor.cache_location())"], env=env, capture_output=True,
                         text=True, check=True, timeout=120).stdout.split()
    assert out[0].startswith(str(tmp_path / "ballbal" / "numba-")) and out[1] == "True"


def test_the_table_aligns_one_line_per_check():
    table = dr.format_table([dr.Check("python", dr.OK, "3.11.7"),
                             dr.Check("fri packet", dr.FAIL, "nothing", "check the cable")])
    lines = table.splitlines()
    assert lines == ["python      ok    3.11.7", "fri packet  FAIL  nothing  -> check the cable"]
    with pytest.raises(ValueError, match="verdict"):
        dr.Check("x", "bad", "")


# --- the command ---------------------------------------------------------------------------------

runner = CliRunner()


def test_the_command_prints_the_table_and_exits_1_on_a_failure(monkeypatch):
    requests = []

    def diagnose(request):
        requests.append(request)
        return [dr.Check("fri packet", dr.FAIL, "nothing", "check")]

    monkeypatch.setattr(dr, "diagnose", diagnose)
    result = runner.invoke(app, ["doctor", "--krc-address", "192.168.0.20", "--client-port",
                                 "50000", "--camera-left", "0", "--camera-right", "1"])
    assert result.exit_code == 1 and result.output == "fri packet  FAIL  nothing  -> check\n"
    (request,) = requests
    assert (request.krc_host, request.client_port, request.krc_port) == ("192.168.0.20", 50000,
                                                                         None)
    assert (request.camera_left, request.camera_right, request.real_rig) == ("0", "1", True)
    assert request.calibration == VIRTUAL_RIG_CALIBRATION and request.frame_rate_hz == 50.0
    monkeypatch.setattr(dr, "diagnose", lambda request: [dr.Check("python", dr.OK, "3.11")])
    assert runner.invoke(app, ["doctor"]).exit_code == 0
    virtual_krc = cli_doctor.doctor_request(None, LOOPBACK, None, None, None, None, None)
    assert not virtual_krc.real_rig  # the virtual rig's calibration is fine for it


@pytest.mark.parametrize("args, fragment", [
    (["--krc-address", "192.168.0"], "--krc-address"),
    (["--camera-left", "0"], "--camera-left/--camera-right"),
])
def test_bad_options_are_one_line(args, fragment):
    result = runner.invoke(app, ["doctor", *args])
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert result.exit_code == 1 and len(lines) == 1 and fragment in lines[0], result.output
    assert lines[0].startswith("error: ")


def test_a_port_out_of_range_is_a_usage_error():
    result = runner.invoke(app, ["doctor", "--krc-port", "0"])
    assert result.exit_code == 2 and "--krc-port" in result.output
