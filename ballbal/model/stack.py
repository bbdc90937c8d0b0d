"""Fixed-size scratch arrays on the stack for the compiled kernels (no heap allocation).

``stack_buffer(n)`` inside a numba function returns an uninitialised float64 array (n,) whose
storage lives in that function's stack frame: it costs nothing per call, where ``np.empty``
costs a heap allocation and a release (~35 ns each, as much as half of a plant evaluation).
``n`` must be an integer literal. The array is valid only inside the function that called
``stack_buffer`` (never return it or store it in a longer-lived array); it is not reference
counted.
"""

from __future__ import annotations

from ballbal._numba import numba  # noqa: F401  (the compiled-code cache first)
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic


@intrinsic
def stack_buffer(typingctx, size):
    """(size,) uninitialised float64 scratch array on the caller's stack; size a literal int."""
    if not isinstance(size, types.IntegerLiteral):
        return None
    n = size.literal_value
    array_type = types.Array(types.float64, 1, "C")

    def codegen(context, builder, signature, args):
        data = cgutils.alloca_once(builder, context.get_value_type(types.float64), size=n)
        array = context.make_array(array_type)(context, builder)
        intp = context.get_value_type(types.intp)
        context.populate_array(array, data=data, shape=[intp(n)], strides=[intp(8)],
                               itemsize=intp(8), meminfo=None)
        return array._getvalue()

    return array_type(size), codegen
