"""Rig loop benchmark: ``ballbal run`` on the virtual rig, the two latencies of the issue.

Runs the loop (vision, EKF, LQR, supervisor in this process; the FRI client in its own process;
the virtual rig -- simulated KRC, ball, two rendered Bayer cameras -- in a third) for
``--seconds`` with the basketball held at the centre, then reads the run directory and prints

- frame arrival -> FRI command (frame published on the camera link -> the first FRI answer that
  carries the frame's command), p50 / p99 / max; target p99 <= 5 ms (the thesis' vision delay,
  for scale: 60 ms); and the same over the frames with no host stall shortly before their
  command (``rig/analysis/latency.host_stalls``: what the loop takes where the host kept real time);
- FRI answer turnaround (KRC packet received -> answer sent, every packet at the 2 ms cycle
  while vision runs), p50 / p99 / max; target p99 <= 1 ms; and what the KRC saw: answers
  missed, quality;
- the parts of that latency (link -> loop, vision, estimator + controller, the wait for the
  next FRI answer), frames processed vs published, the threads' priorities, and the machine's
  load average, which decides much of the rest on a shared 2-core host.

    python benchmarks/bench_rig.py [--seconds 20] [--experiment experiments/mpc-tilt-bound.yaml]

``--experiment`` runs another experiment than the basketball at the centre (e.g. the MPC's, to
see what its solves add to the latency).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
from pathlib import Path

import numpy as np

from ballbal.rig.analysis.analyze import load_run
from ballbal.rig.analysis.latency import HOST_STALL, STALL_REACH, latencies
from ballbal.rig.runtime.run import execute_run

TARGETS_MS = {"frame_to_fri": 5.0, "frame_to_fri_clear": 5.0, "fri_answer": 1.0}


def _stats(values: np.ndarray) -> str:
    values = 1e3 * values[np.isfinite(values)]
    p50, p99 = np.percentile(values, [50, 99])
    return f"p50 {p50:6.2f} ms  p99 {p99:6.2f} ms  max {values.max():6.2f} ms  (n {values.size})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--experiment", type=Path, default=None,
                        help="experiment YAML (default: the basketball at the centre)")
    args = parser.parse_args()
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        experiment = args.experiment
        if experiment is None:
            experiment = Path(tmp) / "bench-rig.yaml"
            experiment.write_text("name: bench-rig\nball: basketball\n")
        outcome = execute_run(experiment, duration=args.seconds, out=Path(tmp) / "runs",
                              status=False, figures=False)
        run = load_run(outcome.directory)
        lat = latencies(run)
        steps = run.steps
        end = [e for e in run.events if e.get("kind") == "end"][0]
    rig = end.get("rig") or {}
    krc = rig.get("krc_counts", {})
    camera = rig.get("camera_counts", {})
    what = args.experiment.name if args.experiment else "the basketball at the centre"
    print(f"ballbal run on the virtual rig, {what}, {args.seconds:g} s "
          f"(load average before {load_before[0]:.2f}, after {os.getloadavg()[0]:.2f}, "
          f"{os.cpu_count()} cores)")
    for key, label in (("frame_to_fri", "frame arrival -> FRI command"),
                       ("frame_to_fri_clear", f"  no host stall {1e3 * STALL_REACH:g} ms before"),
                       ("fri_answer", "FRI answer turnaround")):
        values = lat[key]
        p99 = 1e3 * float(np.nanpercentile(values, 99))
        print(f"{label:30s} {_stats(values)}   p99 / target {p99 / TARGETS_MS[key]:.2f} "
              f"(target {TARGETS_MS[key]:g} ms)")
    framed = steps[steps["frame_ok"] == 1]
    handed = (framed["t"] - framed["t_publish"]).to_numpy(float)
    vision = (framed["t_vision"] - framed["t"]).to_numpy(float)
    control = (framed["t_command"] - framed["t_vision"]).to_numpy(float)
    send = run.fri["t_send"].to_numpy(float)
    index = np.searchsorted(send, framed["t_command"].to_numpy(float))
    ok = index < len(send)
    wait = send[index[ok]] - framed["t_command"].to_numpy(float)[ok]
    print(f"host stalls (a waiting real-time thread held up > {1e3 * HOST_STALL:g} ms: the FRI "
          f"thread's wake-ups, the KRC's ticks): {lat['host_stalls'].size}")
    print(f"{'  link -> loop (copy, wake-up)':30s} {_stats(handed)}")
    print(f"{'  vision (find + triangulate)':30s} {_stats(vision)}")
    print(f"{'  estimator + controller + send':30s} {_stats(control)}")
    print(f"{'  command -> next FRI answer':30s} {_stats(wait)}   (the KRC's 2 ms cycle)")
    print(f"{'  CPU time of a step (thread)':30s} {_stats(steps['cpu_step'].to_numpy(float))}")
    frame_latency = (steps["t"] - steps["t_capture"]).to_numpy(float)
    print(f"{'capture -> arrival (rig: 60 ms)':30s} {_stats(frame_latency)}")
    print(f"frames: processed {int((steps['frame_ok'] == 1).sum())}, published by the rig "
          f"{camera.get('published')}, skipped by the rig's renderer {camera.get('skipped_frames')}")
    timing = rig.get("krc_timing", {})
    print(f"KRC: sent {krc.get('sent')}, answered {krc.get('answered')}, missed by the client "
          f"{krc.get('missed')}, late answers {krc.get('late')}, faults {rig.get('krc_faults')}; "
          f"FRI quality per step {json.dumps(dict(steps['fri_quality'].value_counts()), default=int)}")
    print(f"KRC's own lateness: ticks > 1 ms late {timing.get('late_ticks')}, a cycle late "
          f"{timing.get('overruns')}, worst {timing.get('worst_tick_late_us')} us; misses within "
          f"2 cycles after them {timing.get('missed_near_late_ticks')}")
    t_first = float(steps["t"].iloc[0])
    late = sorted(rig.get("krc_late_at", []), key=lambda tl: -tl[1])[:6]
    print("  worst late ticks (s from the loop's first step: ms late): "
          + (", ".join(f"{t - t_first:+.1f}: {1e3 * dt:.1f}" for t, dt in late) or "none"))
    print(f"states per step {json.dumps(dict(steps['state'].value_counts()), default=int)}")
    granted = [e for e in run.events if e.get("message") == "priorities"]
    print(f"priorities: loop {granted[0]['loop'] if granted else '?'}, FRI real-time "
          f"{granted[0]['fri_realtime'] if granted else '?'}, cameras "
          f"{json.dumps(rig.get('camera_priorities'))}, rig {rig.get('rig_priority')}; render "
          f"p50 {1e3 * (rig.get('render_time') or {}).get('p50', float('nan')):.1f} ms")


if __name__ == "__main__":
    main()
