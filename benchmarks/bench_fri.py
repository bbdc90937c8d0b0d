"""FRI client benchmark: answer turnaround under load, the 30 s loopback scenario, fuzz throughput.

1. Turnaround: ``ballbal virtual-krc`` as a separate process at a 2 ms cycle on 127.0.0.1, the
   client (``FriClient``, its own thread) in this process with a 50 Hz controller moving the plate
   in a circle, while another process (or thread, ``--load thread``) keeps a core busy with
   image-processing work (Bayer demosaicing, blur, HSV threshold, moments on 659 x 493 frames).
   Prints receive -> send p50 / p99 / max, the answers the client missed (target: p99 <= 1 ms,
   0 missed), the FRI thread's wake-up delays (a packet's arrival at the socket, the kernel's
   stamp, to its receive: the host's scheduling delay of a waiting real-time thread) with the
   packets skipped after the host held it up, and, apart from them, the simulated KRC's own late ticks (its stalls: a packet it
   sent late still gives the client a full cycle, and an answer is booked when it reached the
   KRC's socket, not when the KRC got round to reading it), and which of the KRC, the FRI
   thread and the controller thread got the real-time priority they asked for
   (``--no-realtime``: none is asked for; ``--pin``: the load on the last CPU, the KRC and the
   client on the others).
2. The issue's 30 s loopback scenario against ``ballbal virtual-krc`` in its own process (the
   CI test runs a ~6 s version at the same 2 ms): handshake, PERFECT
   throughout, 5 cm / 5 deg moves back and forth without an interpolation error, a 0.5 m jump
   clipped by the client's limits, a killed client dropping the KRC to MON.
3. Fuzz: >= 1e5 corrupted / random / valid datagrams through the session: throughput, nothing
   raised, every rejection counted, every command inside the limits.

    python benchmarks/bench_fri.py [--seconds 60] [--scenario-seconds 30] [--fuzz 100000]
"""

from __future__ import annotations

import argparse
import math
import multiprocessing
import os
import re
import socket
import subprocess
import sys
import threading
import time

import numpy as np

from ballbal.robot import fri_protocol as fp
from ballbal.robot import limits as lim
from ballbal.robot.fri_client import FriSession
from ballbal.robot.fri_records import ClientConfig
from ballbal.robot.fri_thread import FriClient
from ballbal.robot.krl_handshake import KrcFault
from ballbal.robot.realtime import (CONTROLLER_PRIORITY, FRI_PRIORITY, drop_realtime,
                                    pin_to_cpus, request_realtime)
from ballbal.robot.transport import UdpTransport

LOOPBACK = "127.0.0.1"


def image_work(stop: threading.Event | None = None, seconds: float = 1e9,
               cpus: set[int] | None = None) -> None:
    """Keep one core busy with vision-like work until ``stop`` is set or ``seconds`` pass
    (on ``cpus`` if given)."""
    import cv2

    if cpus:
        pin_to_cpus(cpus, "image load")

    rng = np.random.default_rng(0)
    bayer = rng.integers(0, 255, (493, 659), dtype=np.uint8)
    end = time.monotonic() + seconds
    while time.monotonic() < end and not (stop is not None and stop.is_set()):
        bgr = cv2.cvtColor(bayer, cv2.COLOR_BayerBG2BGR)
        hsv = cv2.cvtColor(cv2.GaussianBlur(bgr, (5, 5), 1.5), cv2.COLOR_BGR2HSV)
        mask = cv2.inRange(hsv, (5, 80, 80), (25, 255, 255))
        cv2.moments(mask)
        np.percentile(hsv[..., 2], 90)


def start_krc(client_port: int, seconds: float, realtime: bool = True,
              cpus: set[int] | None = None) -> subprocess.Popen:
    """``ballbal virtual-krc`` at 2 ms in a process of its own, talking to ``client_port``."""
    krc = subprocess.Popen([sys.executable, "-m", "ballbal", "virtual-krc", "--port", "0",
                            "--client-port", str(client_port), "--duration", str(seconds)]
                           + ([] if realtime else ["--no-realtime"]),
                           stdout=subprocess.PIPE, text=True)
    if cpus:
        os.sched_setaffinity(krc.pid, cpus)
    return krc


def split_cpus(pin: bool) -> tuple[set[int] | None, set[int] | None]:
    """(CPUs for the FRI processes, CPU for the load): the last CPU for the load if ``pin``."""
    cpus = sorted(os.sched_getaffinity(0))
    if not pin or len(cpus) < 2:
        return None, None
    return set(cpus[:-1]), {cpus[-1]}


def host_load() -> str:
    """Load average and the share of CPU time taken by the hypervisor (steal) over 1 s."""
    def cpu() -> list[int]:
        with open("/proc/stat") as stat:
            return [int(v) for v in stat.readline().split()[1:9]]
    try:
        a = cpu()
        time.sleep(1.0)
        d = [y - x for x, y in zip(a, cpu())]
        busy = 1 - d[3] / max(sum(d), 1)
        return (f"load average {os.getloadavg()[0]:.1f}, CPU busy {busy:.0%}, "
                f"steal {d[7] / max(sum(d), 1):.0%}")
    except OSError:
        return f"load average {os.getloadavg()[0]:.1f}"


def steal_by_cpu() -> dict[str, float]:
    """Per CPU, the time the hypervisor has taken from this VM so far, s (``/proc/stat``'s
    steal column, in USER_HZ ticks of 10 ms); empty where not readable."""
    hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    try:
        with open("/proc/stat") as stat:
            rows = [line.split() for line in stat if re.match(r"cpu\d", line)]
    except OSError:
        return {}
    return {row[0]: int(row[8]) / hz for row in rows if len(row) > 8}


def turnaround(seconds: float, load: str, realtime: bool, pin: bool) -> None:
    fri_cpus, load_cpus = split_cpus(pin)
    if fri_cpus:
        pin_to_cpus(fri_cpus, "FRI client process")
    transport = UdpTransport((LOOPBACK, 0), peer=(LOOPBACK, None))
    krc = start_krc(transport.local_address[1], seconds + 3, realtime, fri_cpus)
    stop = threading.Event()
    loader: multiprocessing.Process | threading.Thread | None = None
    if load == "process":
        loader = multiprocessing.Process(target=image_work, args=(None, seconds + 6, load_cpus),
                                         daemon=True)
    elif load == "thread":
        loader = threading.Thread(target=image_work, args=(stop,), daemon=True)
    if loader is not None:
        loader.start()
    # the controller shares the interpreter lock with the FRI thread: below it, but real-time
    controller = realtime and request_realtime(CONTROLLER_PRIORITY, "controller thread")
    client = FriClient(transport, realtime_priority=FRI_PRIORITY if realtime else None).start()
    session = client.session
    if not client.wait_for(lambda f: f.quality == fp.FriQuality.PERFECT, 10.0):
        sys.exit("the virtual KRC did not reach PERFECT")
    session.request_command_mode()
    if not client.wait_for(lambda f: f.state == fp.FriState.CMD, 3.0):
        sys.exit("no command mode")
    centre = session.feedback().msr_pose
    steal_before = steal_by_cpu()
    start = time.monotonic()
    while (t := time.monotonic() - start) < seconds:   # the 50 Hz controller: a 3 cm circle
        session.set_target_pose(centre + [0.03 * math.sin(t), 0.03 * (1 - math.cos(t)), 0,
                                          0.03 * math.sin(2 * t), 0])
        time.sleep(0.02)
    final = session.feedback()
    steal = {cpu: t - steal_before.get(cpu, 0.0) for cpu, t in steal_by_cpu().items()}
    out = krc.communicate(timeout=30)[0]
    stats = client.statistics()
    client.stop()
    transport.close()
    stop.set()
    if controller:
        drop_realtime()
    counts = dict(re.findall(r"(\w+)=(\d+)", out))
    print(f"turnaround ({seconds:g} s at 2 ms, load: {load}, CPUs pinned: "
          f"{f'FRI {sorted(fri_cpus)}, load {sorted(load_cpus)}' if fri_cpus else 'no'}; "
          f"SCHED_FIFO granted: KRC {counts.get('realtime') == '1'}, FRI thread "
          f"{stats.realtime}, controller {bool(controller)}): n={stats.answered} "
          f"p50={stats.turnaround_p50 * 1e6:.0f} us p99={stats.turnaround_p99 * 1e6:.0f} us "
          f"max={stats.turnaround_max * 1e6:.0f} us (target p99 <= 1000 us)")
    print(f"  client misses (packets the client did not answer within a cycle of their sending, "
          f"each answer booked at its arrival at the KRC's socket): missed={counts.get('missed')}"
          f" of sent={counts.get('sent')}, answered={counts.get('answered')}, late answers="
          f"{counts.get('late')}, KRC faults={counts.get('faults')}; still in CMD at the end: "
          f"{final.state == fp.FriState.CMD} (target: missed=0)")
    print(f"  KRC's own lateness (its stalls, not the client's): ticks more than half a cycle "
          f"late={counts.get('late_ticks')}, a whole cycle late={counts.get('overruns')}, worst "
          f"tick lateness={counts.get('worst_tick_late_us')} us; of the client's misses "
          f"{counts.get('missed_near_late_ticks')} fell within 2 cycles after such a late tick "
          f"(the host held up the KRC too)")
    print(f"  FRI thread's wake-up (a packet's arrival at its socket -> received; the host's "
          f"scheduling delay of the waiting thread): p50={stats.wakeup_p50 * 1e6:.0f} us "
          f"p99={stats.wakeup_p99 * 1e6:.0f} us max={stats.wakeup_max * 1e6:.0f} us; held up "
          f"> {ClientConfig().held_up_after * 1e3:g} ms (woken late, or off the CPU in an "
          f"answer): {stats.held_up} times; the {stats.held_up_stale} packets that queued up "
          f"meanwhile were skipped for the newest (answers missed while the thread was not "
          f"running)")
    print("  hypervisor steal during the run (the VM's CPUs descheduled by its host; a thread "
          "then seems to run while it does not, so its hold-ups hide from the checks above): "
          + (", ".join(f"{cpu} {1e3 * t:.0f} ms" for cpu, t in sorted(steal.items()))
             or "not readable"))
    print(f"  client: rejected={stats.rejected} foreign={stats.dropped_foreign} "
          f"stale={stats.stale} "
          f"missed_sequence={stats.missed_sequence} quality_seen={stats.quality_seen}")
    print(f"  after: {host_load()}")


def hold(session: FriSession, pose: np.ndarray, seconds: float) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        session.set_target_pose(pose)
        time.sleep(0.02)


def scenario(seconds: float, realtime: bool) -> None:
    home = np.zeros(5)  # the virtual KRC's default home pose
    transport = UdpTransport((LOOPBACK, 0), peer=(LOOPBACK, None))
    address = transport.local_address
    krc = start_krc(address[1], seconds + 20, realtime)
    controller = realtime and request_realtime(CONTROLLER_PRIORITY, "controller thread")
    client = FriClient(transport, realtime_priority=FRI_PRIORITY if realtime else None).start()
    session = client.session
    client.wait_for(lambda f: f.state == fp.FriState.MON, 10.0)
    session.request_command_mode()
    entered = client.wait_for(lambda f: f.state == fp.FriState.CMD, 5.0)
    before = session.statistics().quality_seen
    move = home + [0.05, 0.0, 0.0, 0.0, math.radians(5)]
    errors, faults = [], set()
    t0 = time.monotonic()
    while time.monotonic() - t0 < seconds - 2:
        for pose in (move, home):
            hold(session, pose, 1.0)
            feedback = session.feedback()
            errors.append(np.abs(feedback.msr_pose - pose).max())
            if feedback.state != fp.FriState.CMD or feedback.fault:
                faults.add(KrcFault(feedback.fault).name)
    hold(session, move + [0.5, 0, 0, 0, 0], 1.0)
    stats, feedback = client.statistics(), session.feedback()
    after = stats.quality_seen
    client.stop()
    transport.close()
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)   # listens where the client was
    raw.bind(address)
    raw.settimeout(1.0)
    t_kill = time.monotonic()
    state = fp.FriState.CMD
    while state == fp.FriState.CMD and time.monotonic() - t_kill < 1.0:
        packet = raw.recv(2048)
        state, fault = fp.FriState(packet[144]), KrcFault(packet[72 + 56])
    dropped = time.monotonic() - t_kill
    raw.close()
    krc.kill()
    krc.communicate()
    if controller:
        drop_realtime()
    not_perfect = sum(after[q] - before[q] for q in after if q != "PERFECT")
    print(f"scenario ({seconds:g} s loopback at 2 ms, KRC in its own process): CMD entered="
          f"{entered}, non-PERFECT packets in CMD={not_perfect} of "
          f"{sum(after.values()) - sum(before.values())}, faults={sorted(faults) or 'none'}")
    print(f"  {len(errors)} moves of 5 cm / 5 deg: worst |measured - target| after 1 s "
          f"{max(errors) * 1e6:.0f} (um or urad, noise included); 0.5 m jump clipped "
          f"{stats.shaped['WORKSPACE']} cycles, plate x {feedback.msr_pose[0] - home[0]:.4f} m "
          f"from home (box 0.15 m), still in {feedback.state.name}")
    print(f"  killed client: KRC in {state.name} with fault {fault.name} after "
          f"{dropped * 1e3:.0f} ms; SCHED_FIFO granted: FRI thread {stats.realtime}, controller "
          f"{bool(controller)}; after: {host_load()}")


def fuzz(n: int) -> None:
    rng = np.random.default_rng(11)
    home = lim.frame_from_pose(np.array([0.5, 0.0, 0.4, 0.0, 0.0]))
    base = fp.PacketBuffer(fp.MSR_DTYPE)
    base.view("intf.desired_cmd_sample_time")[0] = 0.002
    base.view("intf.quality")[0] = fp.FriQuality.PERFECT
    base.view("robot.power")[0] = 0x7F
    base.view("data.cmd_cart_pos")[...] = home
    base.view("data.msr_cart_pos")[...] = home
    datagrams, kinds = [], []
    for seq in range(n):
        base.write_header(seq, 0)
        base.view("intf.state")[0] = fp.FriState.MON if rng.random() < 0.005 else fp.FriState.CMD
        packet = bytearray(base.data)
        kind = rng.choice(["valid", "valid", "valid", "truncated", "oversized", "wrong_id",
                           "random", "flip", "flip"])
        if kind == "truncated":
            packet = packet[:rng.integers(0, 916)]
        elif kind == "oversized":
            packet += rng.bytes(int(rng.integers(1, 64)))
        elif kind == "wrong_id":
            packet[6:8] = int(rng.integers(0, 0x2006)).to_bytes(2, "little")
        elif kind == "random":
            packet = bytearray(rng.bytes(916 if rng.random() < 0.5 else int(rng.integers(0, 2000))))
        elif kind == "flip":
            for bit in rng.integers(0, 916 * 8, rng.integers(1, 9)):
                packet[bit // 8] ^= 1 << (bit % 8)
        datagrams.append(bytes(packet))
        kinds.append(kind)
    config = ClientConfig()
    session = FriSession(config, clock=lambda: 0.0)
    session.request_command_mode()
    prev: np.ndarray | None = None
    u_prev = np.zeros(6)
    checked = broken = raised = 0
    in_session = 0.0
    start = time.perf_counter()
    for k, data in enumerate(datagrams):
        if k % 10 == 0:
            session.set_target_pose(np.array([0.5, 0, 0.4, 0, 0]) + rng.uniform(-0.3, 0.3, 5))
        t0 = time.perf_counter()
        try:
            answer = session.receive(data, k * 0.002)
        except Exception:  # noqa: BLE001 - counting what must never happen
            raised += 1
            continue
        finally:
            in_session += time.perf_counter() - t0
        if answer is None:
            continue  # rejected: the session's command run goes on
        if data[144] != 2 or data[180:182] == b"\0\0":
            prev = None
            continue
        frame = np.frombuffer(bytes(answer[172:220]), "<f4").reshape(3, 4).astype(float)
        if prev is not None and session.start_frame is not None and not np.array_equal(frame,
                                                                                      prev):
            c_prev = lim.relative_coordinates(prev, session.start_frame)
            c = lim.relative_coordinates(frame, session.start_frame)
            broken += lim.check_step(c_prev, u_prev, c, session.command_period,
                                     config.limits) != lim.Violation.NONE
            u_prev, checked = c - c_prev, checked + 1
        elif prev is None:
            u_prev = np.zeros(6)
        prev = frame
    elapsed = time.perf_counter() - start
    stats = session.statistics()
    sure = sum(k in ("truncated", "oversized", "wrong_id") for k in kinds)
    print(f"fuzz: {n} datagrams, {n / in_session:,.0f} /s through the session "
          f"({in_session / n * 1e6:.1f} us each, the limit step of commanding ones included; "
          f"{elapsed:.1f} s with the checks)")
    print(f"  raised={raised} answered={stats.answered} rejected={stats.rejected} "
          f"(>= {sure} certainly bad) answered+rejected={stats.answered + stats.rejected}; "
          f"moving commands checked={checked}, failing the limit check={broken}")
    print(f"  rejections by field: {dict(sorted(stats.rejected_by_field.items()))}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="turnaround run, s")
    parser.add_argument("--scenario-seconds", type=float, default=30.0)
    parser.add_argument("--fuzz", type=int, default=100_000, help="datagrams")
    parser.add_argument("--load", choices=("process", "thread", "none"), default="process")
    parser.add_argument("--no-realtime", dest="realtime", action="store_false",
                        help="ask for no SCHED_FIFO priority anywhere")
    parser.add_argument("--pin", action="store_true",
                        help="the load on the last CPU, the FRI processes on the others")
    args = parser.parse_args()
    print(f"host: {multiprocessing.cpu_count()} cores, python {sys.version.split()[0]}, "
          f"{host_load()}")
    if args.fuzz:
        fuzz(args.fuzz)
    if args.scenario_seconds:
        scenario(args.scenario_seconds, args.realtime)
    if args.seconds:
        turnaround(args.seconds, args.load, args.realtime, args.pin)


if __name__ == "__main__":
    main()
