"""The generated model compiled once and called by name: the numbers of the generated Python,\nstrided arrays too."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from ballbal.model import _generated as gen
from ballbal.model import ball

NAMES = [f"{v}_{s}" for v in ("physical", "thesis") for s in ("flat", "rounded")]


@numba.njit
def _call_shared(code, b, pl, prm, a, out):
    ball._system(code, b, pl, prm, a, out)
    ball._residual_jacobian(code, b, pl, prm, a, out[12:])


@pytest.mark.parametrize("code", range(4), ids=NAMES)
def test_the_shared_code_computes_what_the_generated_python_computes(code):
    rng = np.random.default_rng(code)
    b = rng.normal(0.0, 0.05, 5)
    pl = rng.normal(0.0, 0.05, 15)
    prm = np.array([0.122, 0.94, 0.0093, 9.81, 0.02, 0.4])
    a = rng.normal(0.0, 1.0, 3)
    compiled = np.full(12 + 51, np.nan)
    _call_shared(code, b, pl, prm, a, compiled)
    python = np.full(12 + 51, np.nan)
    getattr(gen, f"{NAMES[code]}_system")(b, pl, prm, a, python)
    getattr(gen, f"{NAMES[code]}_jac")(b, pl, prm, a, python[12:])
    assert np.all(np.isfinite(compiled))
    # the same expressions; Python's ``**`` and numba's may differ in the last bit
    np.testing.assert_allclose(compiled, python, rtol=1e-13, atol=1e-15)


def test_strided_arrays_give_the_numbers_of_contiguous_ones():
    rng = np.random.default_rng(7)
    b, pl, a = rng.normal(0.0, 0.05, (5, 2)), rng.normal(0.0, 0.05, (15, 2)), rng.normal(size=3)
    prm = np.array([0.122, 0.94, 0.0093, 9.81, 0.02, 0.4])
    strided_out = np.full((63, 2), np.nan)
    _call_shared(1, b[:, 1], pl[:, 0], prm, a, strided_out[:, 0])  # every other entry
    contiguous = np.full(63, np.nan)
    _call_shared(1, b[:, 1].copy(), pl[:, 0].copy(), prm, a, contiguous)
    np.testing.assert_array_equal(strided_out[:, 0], contiguous)
    assert np.all(np.isnan(strided_out[:, 1]))  # nothing written beside the view
