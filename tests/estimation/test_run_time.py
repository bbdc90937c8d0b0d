"""``replay_kernel.run_time``: a constant passed through it compiles the callee once."""

from __future__ import annotations

import numba

from ballbal.estimation.replay_kernel import run_time


@numba.njit
def _pick(flag, a, b):
    return a if flag else b


@numba.njit
def _both(a, b):
    return _pick(run_time(True), a, b), _pick(run_time(False), a, b), _pick(False, a, b)


def test_both_values_share_one_compilation_and_keep_their_value():
    assert _both(1.0, 2.0) == (1.0, 2.0, 2.0)
    kinds = sorted(str(signature[0]) for signature in _pick.signatures)
    # run_time(True) and run_time(False): one boolean version; the bare constant its own
    assert kinds == ["Literal[bool](False)", "bool"]
