"""Code compiled once, to machine code, and called by name from every kernel that needs it.

A numba kernel carries its own copy of every numba function it calls: the callees' IR is linked
into the kernel and optimised and translated to machine code again with it. For the generated
model (``_generated.py``, long straight-line expressions) that repeat was most of the first
run's compile time, paid in every kernel that reaches the plant (the right-hand side, the
integrators, the EKF transition, the closed loop, ...).

:class:`SharedTable` compiles each generated function as a C function (``numba.cfunc``, cached
like any kernel) when it is first asked for, and enters its address in a table known to the
JIT linker under a fixed name; a kernel holds a load from the table and a call, not the
function's body, so each body is compiled once per machine, and a process compiles only the
model variants it uses (``ball.ensure_variant``). The call is an ordinary (not inlined)
function call, a few nanoseconds, and the arithmetic is the same, so the results are bit for
bit those of the inlined code. The generated functions take five float64 arrays (``b, pl, prm,
a, out``, see ``_generated.py``); the call passes their data pointers. An array not known to be
contiguous (a strided view, numba's layout ``A``) goes through a copy on the stack (at most
``MAX_LENGTH`` entries), copied back after the call.

:func:`by_name` does the same for a kernel that several compiled loops reach through other
kernels: ``estimation.replay_kernel.estimator_step`` (the EKF with the delay replay, about half
of the closed loop's machine code) is compiled once for the argument types the loops pass and
registered under a fixed name; ``sim.loop_kernel`` calls it by that name instead of linking a
copy that numba would optimise again in every kernel above it. Such a kernel is compiled (or
loaded from the cache) when the module binding it is imported, so the name is known before any
caller is loaded from the cache.

Measured with ``benchmarks/bench_compile.py`` (the first ``simulate`` on an empty cache, CPU
s): 57 with the whole model compiled at import and the estimator linked into the loop; 50 with
the estimator called by name; with the variants compiled as needed, see the README.
"""
from __future__ import annotations

import ctypes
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
announce_compiling()  # before the first kernel of the process is compiled, when not cached

#: Longest array a strided argument may be (the generated Jacobian's output: 51).
MAX_LENGTH = 64

def _call_arrays(context, builder, array_types, values, emit) -> None:
    """``emit(pointers)``: a call with the data pointers of the float64 arrays ``values``,
    strided ones through a stack copy (copied back after the call)."""
    arrays = [(t, context.make_array(t)(context, builder, v))
              for t, v in zip(array_types, values)]
    copies = [None if t.layout == "C" else _stack_copy(context, builder, t, array)
              for t, array in arrays]
    emit([array.data if copy is None else copy for (_, array), copy in zip(arrays, copies)])
    for (t, array), copy in zip(arrays, copies):
        if copy is not None:
            _copy(context, builder, t, array, copy, back=True)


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


class SharedTable:
    """Generated functions of one signature (:func:`shared`'s), compiled one by one when first
    asked for, and called through a table of their addresses.

    A kernel calls ``table.call(index, b, pl, prm, a, out)``: it loads entry ``index`` of a
    table of function pointers known to the JIT linker by a fixed name, and calls it. The
    table is filled by :meth:`ensure` (the function compiled, or loaded from the cache), so a
    process compiles the variants it uses and no other: the first ``simulate`` of the physical
    model on a flat plate compiles 2 of the 8 generated functions (about 2 CPU s instead of 8).
    A kernel that reaches an entry not yet ensured raises ``RuntimeError`` (a program error:
    ``ball.ensure_variant`` is called wherever a variant's code is handed to the kernels).
    """

    def __init__(self, name: str, functions: tuple[Callable, ...]) -> None:
        self.name = f"ballbal_{name}_table"
        self.functions = functions
        self._compiled: list = [None] * len(functions)
        self._addresses = (ctypes.c_void_p * len(functions))()
        llvm.add_symbol(self.name, ctypes.addressof(self._addresses))
        self.call = self._intrinsic()

    def ensure(self, index: int) -> None:
        """Compile (or load from the cache) function ``index`` and enter its address."""
        if self._compiled[index] is None:
            compiled = numba.cfunc(_SIGNATURE, cache=True, error_model="numpy")(
                self.functions[index])
            self._compiled[index] = compiled
            self._addresses[index] = compiled.address

    def _intrinsic(self) -> Callable:
        table_name, size = self.name, len(self.functions)
        message = f"{table_name}: generated function not compiled (ball.ensure_variant)"

        def typer(typingctx, index, b, pl, prm, a, out):
            arrays = (b, pl, prm, a, out)
            if not (isinstance(index, types.Integer) and all(
                    isinstance(t, types.Array) and t.dtype == types.float64 and t.ndim == 1
                    for t in arrays)):
                return None
            return types.void(index, *arrays), codegen

        def codegen(context, builder, signature, args):
            pointer = context.get_value_type(types.float64).as_pointer()
            function_type = ir.FunctionType(ir.VoidType(), [pointer] * N_ARGUMENTS)
            entry_type = function_type.as_pointer()
            table_type = ir.ArrayType(entry_type, size)
            table = builder.module.globals.get(table_name)
            if table is None:
                table = ir.GlobalVariable(builder.module, table_type, name=table_name)
                table.linkage = "external"
            index = context.cast(builder, args[0], signature.args[0], types.intp)
            entry = builder.load(builder.gep(table, [ir.Constant(ir.IntType(32), 0), index]))
            with builder.if_then(cgutils.is_null(builder, entry), likely=False):
                context.call_conv.return_user_exc(builder, RuntimeError, (message,))
            _call_arrays(context, builder, signature.args[1:], args[1:],
                         lambda data: builder.call(entry, data))
            return context.get_dummy_value()

        typer.__name__ = self.name
        return intrinsic(typer)
