"""Push recovery: push size vs time back within 5 mm, peak excursion and peak tilt.

For each controller variant, the basketball rests at the centre (thesis camera noise 1.5 cm,
3-frame vision delay, the estimator started from the cameras) and gets one push at 6 s, of
each size in ``--sizes`` and each of 8 directions, with ``--seeds`` seeds each. Prints one
row per (variant, size): worst and median recovery, peak excursion, peak tilt, balls lost;
writes ``push_study.png`` (recovery time and peak tilt against push size, median and worst).

    python benchmarks/push_study.py [--experiment experiments/push.yaml] [--out DIR]

``--rolling-in`` instead: the ball of ``experiments/rolling-in.yaml`` put down 10 cm off the
centre rolling towards it at 0.2 m/s, from each of 8 directions, ``--seeds`` seeds each; prints
when it settled for good within 5 mm (median, worst, how many within 2.5 s) and the peaks.

``--seed-spread N``: the experiment as it is (``experiments/push.yaml``: eight pushes) with N
noise seeds, and how much two runs that differ only in their camera noise differ push by push:
the yardstick for comparing a simulated run with a rig run, whose noise is its own.
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import numpy as np
import yaml

from ballbal.config import experiment_from_mapping, find_experiment
from ballbal.sim.closed_loop import simulate
from ballbal.sim.output import event_responses_of

#: s: when the push comes (the estimator started from the cameras has settled by then)
PUSH_AT = 6.0
#: name -> sections merged over the experiment: the default and the alternatives compared
VARIANTS = {
    "default": {},
    "integral action": {"controller": {"integral": True}},
    "MPC, |tilt| <= 0.1 rad": {"controller": {"kind": "mpc", "mpc": {"max_tilt": 0.1}}},
    "thesis estimator": {"estimator": {"preset": "thesis"}},
}
#: ``--variants mismatch``: the plant against the model (``disturbances.mismatch``)
MISMATCH = {
    "nominal": {},
    "mass, inertia +30 %": {"disturbances": {"mismatch": {"mass_factor": 1.3,
                                                          "inertia_factor": 1.3}}},
    "mass, inertia -30 %": {"disturbances": {"mismatch": {"mass_factor": 0.7,
                                                          "inertia_factor": 0.7}}},
    "inertia +30 %": {"disturbances": {"mismatch": {"inertia_factor": 1.3}}},
    "inertia -30 %": {"disturbances": {"mismatch": {"inertia_factor": 0.7}}},
    "vision delay +1 frame": {"disturbances": {"mismatch": {"ball_delay_frames": 1}}},
    "vision delay -1 frame": {"disturbances": {"mismatch": {"ball_delay_frames": -1}}},
    "robot poles +30 %": {"disturbances": {"mismatch": {"robot_pole_factor": 1.3}}},
    "robot poles -30 %": {"disturbances": {"mismatch": {"robot_pole_factor": 0.7}}},
}


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for key, value in over.items():
        out[key] = _merge(out.get(key) or {}, value) if isinstance(value, dict) else value
    return out


def study(base: dict, variant: dict, sizes: list[float], seeds: int) -> dict[float, dict]:
    """Per push size: recovery times (s), peak excursions (m), peak tilts (rad), lost count."""
    rows = {}
    for size in sizes:
        recovery, peak, tilt, lost = [], [], [], 0
        for direction in range(8):
            angle = direction * math.pi / 4
            dv = [round(size * math.cos(angle), 6), round(size * math.sin(angle), 6)]
            doc = _merge(_merge(base, variant), {
                "simulation": {"duration": PUSH_AT + 4.0, "linear": False}})
            doc["disturbances"] = {**doc.get("disturbances", {}),
                                   "pushes": [{"time": PUSH_AT, "dv": dv}]}
            experiment = experiment_from_mapping(doc, "push_study")
            for seed in range(seeds):
                result = simulate(experiment, seed=seed)
                (response,) = event_responses_of(result)
                lost += response.lost
                recovery.append(response.recovery_time)
                peak.append(response.peak_excursion)
                after = result.t >= PUSH_AT
                tilt.append(float(np.max(np.hypot(result.states[after, 3],
                                                  result.states[after, 4]))))
        rows[size] = {"recovery": np.array(recovery), "peak": np.array(peak),
                      "tilt": np.array(tilt), "lost": lost}
    return rows


def rolling_in(seeds: int, experiment: str = "rolling-in") -> None:
    """Print the rolling-in study (see the module docstring)."""
    base = yaml.safe_load(find_experiment(experiment).read_text())
    (placement,) = base["disturbances"]["placements"]
    distance = float(np.hypot(*placement["position"]))
    speed = float(np.hypot(*placement["velocity"]))
    recovery, peak, tilt = [], [], []
    for direction in range(8):
        angle = direction * math.pi / 4
        unit = np.array([math.cos(angle), math.sin(angle)])
        doc = dict(base)
        doc["disturbances"] = {**base["disturbances"], "placements": [{
            "time": placement["time"], "position": np.round(distance * unit, 6).tolist(),
            "velocity": np.round(-speed * unit, 6).tolist()}]}
        experiment_ = experiment_from_mapping(doc, "rolling-in study")
        for seed in range(seeds):
            result = simulate(experiment_, seed=seed)
            (response,) = event_responses_of(result)
            recovery.append(response.recovery_time)
            peak.append(response.peak_excursion)
            tilt.append(float(np.max(np.hypot(result.states[:, 3], result.states[:, 4]))))
    rec = np.array(recovery)
    print(f"rolling in from {1e3 * distance:.0f} mm at {speed:.2f} m/s, 8 directions x {seeds} "
          f"seeds: settled within 5 mm median {np.median(rec):.2f} s, worst {np.max(rec):.2f} s, "
          f"{int(np.sum(rec <= 2.5))} of {rec.size} within 2.5 s; peak excursion worst "
          f"{1e3 * np.max(peak):.0f} mm, peak tilt worst {np.max(tilt):.3f} rad")


def seed_spread(experiment: str, seeds: int) -> None:
    """Print the seed spread of the experiment's events (see the module docstring)."""
    from ballbal.config import load_experiment

    loaded = load_experiment(experiment)
    rec = np.array([[ev.recovery_time for ev in event_responses_of(simulate(loaded, seed=s))
                     if ev.kind == "push"] for s in range(seeds)])
    first, second = np.triu_indices(seeds, 1)
    a, b = rec[first], rec[second]
    both = np.isfinite(a) & np.isfinite(b)
    gap = np.abs(a[both] - b[both])
    print(f"{loaded.name}: {rec.shape[1]} pushes x {seeds} seeds; recovery median per seed "
          + ", ".join(f"{np.median(r):.2f}" for r in rec) + " s")
    print(f"two seeds, the same push ({a.size} pairs): both back within 5 mm before the next "
          f"push in {int(both.sum())}, only one of them in {int(np.sum(np.isfinite(a) ^ np.isfinite(b)))}; "
          f"where both, |difference| median {np.median(gap):.2f} s, 90th percentile "
          f"{np.percentile(gap, 90):.2f} s, max {np.max(gap):.2f} s, over 0.5 s in "
          f"{100 * np.mean(gap > 0.5):.0f} %")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--experiment", default="experiments/push.yaml")
    parser.add_argument("--sizes", default="0.1,0.15,0.2,0.25,0.3")
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--variants", default=",".join(VARIANTS),
                        help="comma-separated names of VARIANTS, or 'mismatch' (MISMATCH)")
    parser.add_argument("--ball", default=None, help="a ball preset instead of the file's")
    parser.add_argument("--out", default=".")
    parser.add_argument("--rolling-in", action="store_true",
                        help="the rolling-in study instead of the pushes")
    parser.add_argument("--seed-spread", type=int, default=0, metavar="N",
                        help="the experiment's own pushes with N seeds, compared push by push")
    args = parser.parse_args()
    if args.seed_spread:
        seed_spread(args.experiment, args.seed_spread)
        return
    if args.rolling_in:
        rolling_in(args.seeds)
        return
    base = yaml.safe_load(find_experiment(args.experiment).read_text())
    base.pop("disturbances", None)
    if args.ball:
        base["ball"] = args.ball
    table = MISMATCH if args.variants == "mismatch" else VARIANTS
    names = list(MISMATCH) if args.variants == "mismatch" else args.variants.split(",")
    sizes = [float(s) for s in args.sizes.split(",")]
    results = {}
    start = time.perf_counter()
    for name in names:
        results[name] = study(base, table[name], sizes, args.seeds)
        for size, row in results[name].items():
            rec = row["recovery"]
            print(f"{name:<24} |dv| {size:.2f} m/s: back within 5 mm median {np.median(rec):.2f}"
                  f" s, worst {np.max(rec):.2f} s; peak excursion worst "
                  f"{1e3 * np.max(row['peak']):.0f} mm; peak tilt worst {np.max(row['tilt']):.3f}"
                  f" rad; lost {row['lost']} of {len(rec)}", flush=True)
    print(f"({time.perf_counter() - start:.0f} s)")
    suffix = "-mismatch" if args.variants == "mismatch" else ""
    _plot(results, sizes, Path(args.out) / f"push_study{suffix}.png",
          base.get("ball", "basketball"))


def _plot(results: dict, sizes: list[float], path: Path, ball: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_rec, ax_tilt) = plt.subplots(1, 2, figsize=(10, 4))
    for name, rows in results.items():
        rec = [rows[s]["recovery"] for s in sizes]
        tilt = [rows[s]["tilt"] for s in sizes]
        line, = ax_rec.plot(sizes, [np.median(r) for r in rec], marker="o", label=name)
        ax_rec.plot(sizes, [np.max(r) for r in rec], ls="--", color=line.get_color())
        ax_tilt.plot(sizes, [np.median(t) for t in tilt], marker="o", color=line.get_color())
        ax_tilt.plot(sizes, [np.max(t) for t in tilt], ls="--", color=line.get_color())
    ax_rec.axhline(2.0, color="grey", lw=0.8, ls=":", label="target 2.0 s")
    ax_rec.set_xlabel("push |dv| [m/s]")
    ax_rec.set_ylabel("time back within 5 mm [s] (solid median, dashed worst)")
    ax_tilt.set_xlabel("push |dv| [m/s]")
    ax_tilt.set_ylabel("peak tilt [rad]")
    for ax in (ax_rec, ax_tilt):
        ax.grid(True, lw=0.3)
    ax_rec.legend(fontsize=8)
    fig.suptitle(f"{ball}, 1.5 cm camera noise, 3-frame delay, estimator from the cameras",
                 fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
