"""The generated model compiled once, to machine code, and called by name from every kernel.

A numba kernel carries its own copy of every numba function it calls: the callees' IR is linked
into the kernel and optimised and translated to machine code again with it. For the generated
model (``_generated.py``, long straight-line expressions) that repeat was most of the first
run's compile time, paid in every kernel that reaches the plant (the right-hand side, the
integrators, the EKF transition, the closed loop, ...).

:func:`shared` compiles one generated function as a C function (``numba.cfunc``, cached like
any kernel), makes its address known to the JIT linker under a fixed name, and returns an
intrinsic that calls it by that name: a kernel using the intrinsic holds a declaration and a
call, not the function's body, so the body is compiled once per machine. The call is an
ordinary (not inlined) function call, a few nanoseconds, and the arithmetic is the same, so
the results are bit for bit those of the inlined code.

:func:`by_name` does the same for a kernel that several compiled loops reach through other
kernels: ``estimation.replay_kernel.estimator_step`` (the EKF with the delay replay, about half
of the closed loop's machine code) is compiled once for the argument types the loops pass and
registered under a fixed name; ``sim.loop_kernel`` calls it by that name instead of linking a
copy that numba would optimise again in every kernel above it. Measured with
``benchmarks/bench_compile.py``: the first ``simulate`` compiles in 50 CPU s instead of 57.
Such a kernel is compiled (or loaded from the cache) when the module binding it is imported, so
the name is known before any caller is loaded from the cache.

The generated functions take five float64 arrays (``b, pl, prm, a, out``, see
``_generated.py``); the intrinsic passes their data pointers. An array not known to be
contiguous (a strided view, numba's layout ``A``) goes through a copy on the stack (at most
``MAX_LENGTH`` entries), copied back after the call.
"""

from __future__ import annotations

import hashlib
import inspect
from collections.abc import Callable

from ballbal._numba import numba  # (first: it names the compiled-code cache)
import llvmlite.binding as llvm
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from ballbal.compile_notice import announce_compiling

#: Arguments of a generated function: five float64 arrays (b, pl, prm, a, out), as pointers.
N_ARGUMENTS = 5
_POINTER = types.CPointer(types.float64)
_SIGNATURE = types.void(*([_POINTER] * N_ARGUMENTS))
#: Longest array a strided argument may be (the generated Jacobian's output: 51).
MAX_LENGTH = 64

announce_compiling()  # the generated model is compiled first (at import), when not cached


def shared(function: Callable) -> Callable:
    """An intrinsic ``f(b, pl, prm, a, out)`` for numba kernels that calls ``function`` compiled
    once (``_generated.py``'s signature: five contiguous float64 arrays, nothing returned)."""
    compiled = numba.cfunc(_SIGNATURE, cache=True, error_model="numpy")(function)
    symbol = f"ballbal_{function.__module__.rsplit('.', 1)[-1]}_{function.__name__}"
    llvm.add_symbol(symbol, compiled.address)

    def typer(typingctx, b, pl, prm, a, out):
        arrays = (b, pl, prm, a, out)
        if not all(isinstance(t, types.Array) and t.dtype == types.float64 and t.ndim == 1
                   for t in arrays):
            return None
        return types.void(*arrays), _codegen

    def _codegen(context, builder, signature, args):
        pointer = context.get_value_type(types.float64).as_pointer()
        callee = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(ir.VoidType(), [pointer] * N_ARGUMENTS), symbol)
        arrays = [(t, context.make_array(t)(context, builder, v))
                  for t, v in zip(signature.args, args)]
        copies = [None if t.layout == "C" else _stack_copy(context, builder, t, array)
                  for t, array in arrays]
        builder.call(callee, [array.data if copy is None else copy
                              for (_, array), copy in zip(arrays, copies)])
        for (t, array), copy in zip(arrays, copies):
            if copy is not None:
                _copy(context, builder, t, array, copy, back=True)
        return context.get_dummy_value()

    typer.__name__ = function.__name__
    return intrinsic(typer)


def _stack_copy(context, builder, array_type, array):
    """A float64 buffer (``MAX_LENGTH``) in the caller's frame holding a strided array's entries."""
    buffer = cgutils.alloca_once(builder, context.get_value_type(types.float64), size=MAX_LENGTH)
    _copy(context, builder, array_type, array, buffer, back=False)
    return buffer


def _copy(context, builder, array_type, array, buffer, back):
    """buffer[i] <- array[i] for the array's entries (or array[i] <- buffer[i] when ``back``)."""
    shape = cgutils.unpack_tuple(builder, array.shape, 1)
    strides = cgutils.unpack_tuple(builder, array.strides, 1)
    with cgutils.for_range(builder, shape[0]) as loop:
        element = cgutils.get_item_pointer2(context, builder, array.data, shape, strides,
                                            array_type.layout, [loop.index])
        slot = builder.gep(buffer, [loop.index])
        source, target = (slot, element) if back else (element, slot)
        builder.store(builder.load(source), target)


def by_name(dispatcher, argument_types: tuple) -> Callable:
    """An intrinsic that calls ``dispatcher`` (a ``numba.njit(cache=True)`` kernel) compiled
    once for ``argument_types``, by a fixed symbol name, so that a kernel calling it holds a
    call and not a copy of its body (see the module docstring; the same for kernels as
    :func:`shared` for the generated model).

    The kernel is compiled (or loaded from the cache) here, at import, so the symbol exists
    before any caller is loaded from the cache. Scalars are converted to the compiled types;
    every other argument must have the compiled type exactly (a typing error names it)."""
    argument_types = tuple(argument_types)
    dispatcher.compile(argument_types)
    result = dispatcher.overloads[argument_types]
    key = hashlib.sha1(str(argument_types).encode()).hexdigest()[:12]
    symbol = f"ballbal_{dispatcher.py_func.__module__.rsplit('.', 1)[-1]}_" \
             f"{dispatcher.py_func.__name__}_{key}"
    llvm.add_symbol(symbol, result.library.get_pointer_to_function(result.fndesc.llvm_func_name))
    return_type = result.signature.return_type
    names = tuple(inspect.signature(dispatcher.py_func).parameters)

    def check(given: tuple):
        for name, have, want in zip(names, given, argument_types):
            have = types.unliteral(have)
            if have == want:
                continue
            if isinstance(want, types.Number | types.Boolean) and isinstance(
                    have, types.Number | types.Boolean):
                continue
            raise numba.core.errors.TypingError(
                f"{dispatcher.py_func.__name__}: argument {name!r} is {have}; compiled for {want}")
        return return_type(*given), _codegen

    def _codegen(context, builder, signature, args):
        args = [context.cast(builder, v, have, want)
                for v, have, want in zip(args, signature.args, argument_types)]
        fnty = context.call_conv.get_function_type(return_type, argument_types)
        fn = cgutils.get_or_insert_function(builder.module, fnty, symbol)
        status, value = context.call_conv.call_function(builder, fn, return_type,
                                                        argument_types, args)
        with cgutils.if_unlikely(builder, status.is_error):
            context.call_conv.return_status_propagate(builder, status)
        return value

    parameters = ", ".join(names)
    namespace = {"check": check}
    exec(f"def typer(typingctx, {parameters}):\n    return check(({parameters},))", namespace)
    typer = namespace["typer"]
    typer.__name__ = dispatcher.py_func.__name__
    return intrinsic(typer)
