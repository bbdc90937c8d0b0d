"""FRI client among hostile datagrams: the simulated KRC at 2 ms in command mode beside a flood
of >= 20,000 datagrams/s from other ports of 127.0.0.1 (stray valid measurement packets,
garbage; ``tests/robot/hostile_peer.py``, the CI test's scenario run longer).

Prints, over the flood: the datagrams sent and the rate reached, the answers that reached a
foreign source (must be 0), the answers the KRC missed split into those lost to the foreign
traffic (the FRI thread busy on the CPU for more than a cycle between answers:
``lost_while_busy``) and those lost to the host's stalls (the rest; with the client's late
answers and packets skipped after the host held it up, and the KRC's own late ticks), and
whether the kernel filters the sources after the pin.

    python benchmarks/bench_fri_hostile.py [--seconds 20] [--rate 20000] [--repeat 1]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests" / "robot"))

from hostile_peer import flood_beside_krc  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--rate", type=float, default=20_000.0, help="datagrams/s")
    parser.add_argument("--repeat", type=int, default=1)
    args = parser.parse_args()
    for k in range(args.repeat):
        load = os.getloadavg()[0]
        run = flood_beside_krc(args.seconds, args.rate)
        flood, krc = run["flood"], run["krc"]
        print(f"run {k + 1}: load {load:.1f} -> {os.getloadavg()[0]:.1f}; FRI thread "
              f"real-time {run['realtime']}; kernel source filter {run['kernel_filter']}")
        print(f"  flood: {flood['sent']} datagrams in {args.seconds:g} s "
              f"({flood['sent'] / args.seconds:,.0f}/s; {flood['valid']} valid packets, "
              f"{flood['refused']} refused by the network), dropped as foreign "
              f"{run['dropped_foreign']}")
        print(f"  answers to a foreign source: {flood['answers']} (must be 0)")
        print(f"  answers sent {run['answered']}; KRC missed {run['krc_missed']}: lost to "
              f"foreign traffic {run['lost_while_busy']}, lost to host stalls "
              f"{run['host_stalls']} (client: {run['late_answers']} late, "
              f"{run['held_up_stale']} skipped after a hold-up; KRC: {krc.get('late_ticks')} "
              f"late ticks, worst {krc.get('worst_tick_late_us', 0) / 1e3:.1f} ms)")


if __name__ == "__main__":
    main()
