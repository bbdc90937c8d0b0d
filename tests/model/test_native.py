"""Code compiled once and called by name (``model.native``): the generated model through its
tables (the numbers of the generated Python, strided arrays too, a variant compiled only when
asked for) and a kernel called by name."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from ballbal.model import _generated as gen
from ballbal.model import ball, native

NAMES = [f"{v}_{s}" for v in ("physical", "thesis") for s in ("flat", "rounded")]


def _ensure_all():
    for code in range(4):
        ball._SYSTEMS.ensure(code)
        ball._JACOBIANS.ensure(code)


@numba.njit
def _call_shared(code, b, pl, prm, a, out):
    ball._system(code, b, pl, prm, a, out)
    ball._residual_jacobian(code, b, pl, prm, a, out[12:])


@pytest.mark.parametrize("code", range(4), ids=NAMES)
def test_the_shared_code_computes_what_the_generated_python_computes(code):
    _ensure_all()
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
    _ensure_all()
    rng = np.random.default_rng(7)
    b, pl, a = rng.normal(0.0, 0.05, (5, 2)), rng.normal(0.0, 0.05, (15, 2)), rng.normal(size=3)
    prm = np.array([0.122, 0.94, 0.0093, 9.81, 0.02, 0.4])
    strided_out = np.full((63, 2), np.nan)
    _call_shared(1, b[:, 1], pl[:, 0], prm, a, strided_out[:, 0])  # every other entry
    contiguous = np.full(63, np.nan)
    _call_shared(1, b[:, 1].copy(), pl[:, 0].copy(), prm, a, contiguous)
    np.testing.assert_array_equal(strided_out[:, 0], contiguous)
    assert np.all(np.isnan(strided_out[:, 1]))  # nothing written beside the view


_TABLE = native.SharedTable("test_native", (gen.physical_flat_system, gen.thesis_flat_system))
_table_call = _TABLE.call


@numba.njit
def _through_the_table(code, b, pl, prm, a, out):
    _table_call(code, b, pl, prm, a, out)


def test_a_table_compiles_only_the_functions_asked_for_and_refuses_the_others():
    rng = np.random.default_rng(3)
    b, pl, a = rng.normal(0.0, 0.05, 5), rng.normal(0.0, 0.05, 15), rng.normal(size=3)
    prm = np.array([0.122, 0.94, 0.0093, 9.81, 0.02, 0.4])
    out = np.full(12, np.nan)
    with pytest.raises(RuntimeError, match="not compiled"):
        _through_the_table(1, b, pl, prm, a, out)
    _TABLE.ensure(1)
    _through_the_table(1, b, pl, prm, a, out)
    python = np.full(12, np.nan)
    gen.thesis_flat_system(b, pl, prm, a, python)
    np.testing.assert_allclose(out, python, rtol=1e-13, atol=1e-15)
    assert _TABLE._compiled[0] is None  # the other function was never compiled


def test_a_simulated_variant_compiles_its_own_functions_only():
    """``plant.compiled`` (what every run hands the kernels) ensures the variant it uses."""
    from ballbal.model import plant
    from ballbal.model.params import BallParams, ModelParams

    params = ModelParams(ball=BallParams(name="b", radius=0.1, mass=1.0, inertia=0.004))
    code = plant.compiled(params).code
    assert ball._SYSTEMS._compiled[code] is not None
    assert ball._JACOBIANS._compiled[code] is not None


# --- kernels called by name (native.KernelByName) ------------------------------------------

@numba.njit
def _weighted(x, weight, count):
    if count < 0:
        raise ValueError("count must be >= 0")
    out = np.empty_like(x)
    for i in range(x.shape[0]):
        out[i] = weight * x[i] * count
    return out, count + 1


def weighted_types():
    return ((numba.float64[::1], numba.float64, numba.int64),
            numba.types.Tuple((numba.float64[::1], numba.int64)))


_BY_NAME = native.KernelByName(_weighted, weighted_types, background=False)
_WEIGHTED = _BY_NAME.call


@numba.njit
def _through_the_name(x, weight, count):
    return _WEIGHTED(x, weight, count)


def test_a_kernel_called_by_name_before_it_is_ready_raises_then_runs_once_ensured():
    assert not _BY_NAME.ready  # not cached (cache=False): compiled by ensure
    with pytest.raises(RuntimeError, match="before it was made ready"):
        _through_the_name(np.ones(2), 1.0, 1)
    _BY_NAME.ensure()
    assert _BY_NAME.ready
    np.testing.assert_array_equal(_through_the_name(np.ones(2), 1.0, 1)[0], [1.0, 1.0])


def test_a_kernel_called_by_name_returns_what_the_kernel_returns():
    _BY_NAME.ensure()
    x = np.arange(4.0)
    out, next_count = _through_the_name(x, 2, 3)  # an int weight: converted to float64
    expected, expected_count = _weighted(x, 2.0, 3)
    np.testing.assert_array_equal(out, expected)
    assert next_count == expected_count == 4


def test_an_exception_in_the_kernel_called_by_name_reaches_the_caller():
    _BY_NAME.ensure()
    with pytest.raises(ValueError, match="count must be >= 0"):
        _through_the_name(np.ones(2), 1.0, -1)


def test_the_caller_holds_a_call_not_a_copy_of_the_kernel():
    _BY_NAME.ensure()
    _through_the_name(np.ones(2), 1.0, 1)
    ir = next(iter(_through_the_name.inspect_llvm().values()))
    lines = [line for line in ir.splitlines() if "@ballbal_test_native__weighted" in line]
    assert any(line.startswith("@") and "external" in line and "global" in line
               for line in lines)  # the table entry: a load and a call, no body
    assert "count must be >= 0" not in ir  # the kernel's body (its error message) is not there


def test_an_argument_of_another_type_is_a_typing_error_naming_it():
    @numba.njit
    def two_dimensional(x):
        return _WEIGHTED(x, 1.0, 1)

    with pytest.raises(numba.core.errors.TypingError, match="argument 'x' is array"):
        two_dimensional(np.ones((2, 2)))


_CHILD_MODULE = """
import numba, numpy as np
from ballbal.model import native

@numba.njit(cache=True)
def twice(x):
    return 2.0 * x

def twice_types():
    return (numba.float64[::1],), numba.float64[::1]

TWICE = native.KernelByName(twice, twice_types)
TWICE.start()
_twice = TWICE.call

@numba.njit(cache=True)
def caller(x):
    return _twice(x) + 1.0
"""

_PARENT = """
import sys, numpy as np
import kernels
started = kernels.TWICE._child is not None
if not kernels.TWICE.ready:
    kernels.caller.compile((kernels.numba.float64[::1],))  # while the child compiles twice
    kernels.TWICE.ensure()
print(started, kernels.TWICE.ready, kernels.caller(np.arange(3.0)).tolist())
"""


def test_a_kernel_not_in_the_cache_is_compiled_by_a_child_while_its_caller_compiles(tmp_path):
    """First process: a child compiles the kernel into the (empty) cache while the parent
    compiles the caller; the parent then loads it. Second process: both load from the cache,
    and no child is started."""
    import os
    import subprocess
    import sys

    (tmp_path / "kernels.py").write_text(_CHILD_MODULE)
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"),
               PYTHONPATH=os.pathsep.join([str(tmp_path), str(native.PACKAGE_ROOT)]))
    env.pop(native._CHILD_FLAG, None)
    runs = [subprocess.run([sys.executable, "-c", _PARENT], env=env, cwd=tmp_path,
                           capture_output=True, text=True, timeout=300) for _ in range(2)]
    for run in runs:
        assert run.returncode == 0, run.stderr
    assert runs[0].stdout.split() == ["True", "True", "[1.0,", "3.0,", "5.0]"]
    assert runs[1].stdout.split() == ["False", "True", "[1.0,", "3.0,", "5.0]"]
