"""How the host kept the virtual rig's real time, for the tests that run it in real time: a test
whose real-time outcome failed asks here whether the host held up the rig's KRC, and skips with
the reason if it did (a failure stays a failure on a host that kept time)."""

from __future__ import annotations

from ballbal.rig.analysis.latency import HOST_STALL


def krc_held_up(rig):
    """How the host held up the virtual rig's KRC (``rig``: its status, as
    :meth:`~ballbal.rig.virtual.process.VirtualRigHandle.status` or a run's end event give it):
    a tick by more than five times ``HOST_STALL`` (answers missed), or a cycle jitter p99 over
    1 ms; None if it kept real time."""
    rig = rig or {}
    late = [late for _, late in rig.get("krc_late_at", []) if late > 5 * HOST_STALL]
    jitter = (rig.get("cycle_jitter") or {}).get("p99", 0.0)
    if not late and not jitter > 1e-3:
        return None
    return (f"{len(late)} KRC ticks held up by more than {5e3 * HOST_STALL:g} ms "
            f"(up to {1e3 * max(late, default=0.0):.1f} ms), cycle jitter p99 "
            f"{1e3 * jitter:.2f} ms")
