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

:class:`KernelByName` does the same for a kernel that compiled loops reach through other
kernels: ``estimation.replay_kernel.estimator_step`` (the EKF with the delay replay, about half
of the closed loop's compile time) is compiled once for the argument types the loops pass and
called through a one-entry table; ``sim.loop_kernel`` holds that call instead of linking a copy
that numba would optimise again in every kernel above it. As its callers need only its
signature, a child process compiles it (when it is not in the cache) while this one compiles
the loop: on two cores the first run takes about the longer of the two, not their sum.

Measured with ``benchmarks/bench_compile.py`` (the first ``simulate`` on an empty cache, CPU
s of this process): 57 with the whole model compiled at import and the estimator linked into
the loop; 50 with the estimator called by name; 41 with the variants compiled as needed; wall
times with the child in the README.
"""
from __future__ import annotations

import ctypes
import hashlib
import inspect
import os
import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path

from ballbal._numba import numba  # (first: it names the compiled-code cache)
import llvmlite.binding as llvm
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from ballbal.compile_notice import announce_compiling

#: The directory holding the ``ballbal`` package (what a child process imports it from).
PACKAGE_ROOT = Path(__file__).resolve().parents[2]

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


class KernelByName:
    """A ``numba.njit(cache=True)`` kernel compiled for one signature and called by name from
    other kernels: ``call`` is an intrinsic that loads the kernel's address from a one-entry
    table known to the JIT linker under a fixed name and calls it, so a kernel calling it holds
    a call, not a copy of its body (see the module docstring).

    The callers need only the signature (``argument_types`` and ``return_type``, checked when
    the kernel is ready), not the kernel itself: when the kernel is not in the compiled-code
    cache, :meth:`start` has a child process compile it into the cache (``background``) while
    this process compiles its callers; :meth:`ensure` (before the first call of a caller, or
    of the kernel itself from Python) waits for the child and loads the kernel, or compiles it
    here if the child failed. Several processes on one cache (test workers, a command and its
    rig) compile it once (``ballbal._numba``: a lock file per kernel).

    In a caller, scalars are converted to the compiled types; every other argument must have
    the compiled type exactly (a typing error names it). A caller run before :meth:`ensure`
    raises ``RuntimeError``.

    ``types_function`` is a module-level function of no arguments giving (argument types,
    return type): the child process imports its module and calls it.
    """

    def __init__(self, dispatcher, types_function: Callable[[], tuple],
                 background: bool = True) -> None:
        self.dispatcher = dispatcher
        self.argument_types, self.return_type = types_function()
        self.argument_types = tuple(self.argument_types)
        self.name = dispatcher.py_func.__name__
        key = hashlib.sha1(str((self.argument_types, self.return_type)).encode()).hexdigest()[:12]
        self.symbol = f"ballbal_{dispatcher.py_func.__module__.rsplit('.', 1)[-1]}_{self.name}_{key}"
        self._address = ctypes.c_void_p(0)
        llvm.add_symbol(self.symbol, ctypes.addressof(self._address))
        self._lock = threading.Lock()
        self._types_function = types_function
        self._background = background and os.environ.get(_CHILD_FLAG) != "1"
        self._child: subprocess.Popen | None = None
        self.call = self._intrinsic()

    def start(self) -> None:
        """Load the kernel if it is in the cache; else (``background``) start the child
        compiling it, once. Call it as early as the kernel is known to be needed."""
        with self._lock:
            if self.ready or self._child is not None:
                return
            if not _in_cache(self.dispatcher, self.argument_types):
                if self._background:
                    self._child = _compile_in_child(self._types_function, self.dispatcher)
                return
        self.ensure()

    @property
    def ready(self) -> bool:
        """True once the kernel's address is in the table."""
        return bool(self._address.value)

    def ensure(self) -> None:
        """Make the kernel ready: wait for the child compiling it (if any), then load it from
        the cache, or compile it (when the child did not leave it there)."""
        with self._lock:
            if self.ready:
                return
            if self._child is not None:
                self._child.wait()
                self._child = None
            self.dispatcher.compile(self.argument_types)  # (waits for a neighbour compiling it)
            result = self.dispatcher.overloads[self.argument_types]
            if result.signature.return_type != self.return_type:
                raise TypeError(f"{self.name} returns {result.signature.return_type}, its callers "
                                f"were compiled for {self.return_type}")
            self._address.value = result.library.get_pointer_to_function(
                result.fndesc.llvm_func_name)

    def _intrinsic(self) -> Callable:
        argument_types, return_type, symbol, name = (self.argument_types, self.return_type,
                                                     self.symbol, self.name)
        names = tuple(inspect.signature(self.dispatcher.py_func).parameters)
        message = f"{name}: called before it was made ready (KernelByName.ensure)"

        def check(given: tuple):
            for parameter, have, want in zip(names, given, argument_types):
                have = types.unliteral(have)
                if have == want:
                    continue
                if isinstance(want, types.Number | types.Boolean) and isinstance(
                        have, types.Number | types.Boolean):
                    continue
                raise numba.core.errors.TypingError(
                    f"{name}: argument {parameter!r} is {have}; compiled for {want}")
            return return_type(*given), codegen

        def codegen(context, builder, signature, args):
            args = [context.cast(builder, v, have, want)
                    for v, have, want in zip(args, signature.args, argument_types)]
            function_type = context.call_conv.get_function_type(return_type, argument_types)
            entry = builder.load(_global(builder.module, symbol, function_type.as_pointer()))
            with builder.if_then(cgutils.is_null(builder, entry), likely=False):
                context.call_conv.return_user_exc(builder, RuntimeError, (message,))
            status, value = context.call_conv.call_function(builder, entry, return_type,
                                                            argument_types, args)
            with cgutils.if_unlikely(builder, status.is_error):
                context.call_conv.return_status_propagate(builder, status)
            return value

        parameters = ", ".join(names)
        namespace = {"check": check}
        exec(f"def typer(typingctx, {parameters}):\n    return check(({parameters},))", namespace)
        typer = namespace["typer"]
        typer.__name__ = name
        return intrinsic(typer)


#: Set in a child process compiling a kernel for its parent (it starts no child of its own).
_CHILD_FLAG = "BALLBAL_COMPILING_FOR_PARENT"
#: Runs in the child: the kernel compiled into the cache, one process at a time per cache.
_CHILD = """
import importlib, sys
module = importlib.import_module(sys.argv[1])
argument_types, _ = getattr(module, sys.argv[3])()
getattr(module, sys.argv[2]).compile(tuple(argument_types))
"""


def _compile_in_child(types_function: Callable, dispatcher) -> subprocess.Popen | None:
    """A child process compiling ``dispatcher`` (a module-level kernel of the module of
    ``types_function``) into the cache; None if it cannot be started."""
    package_root = str(PACKAGE_ROOT)
    path = os.environ.get("PYTHONPATH")
    env = dict(os.environ, **{_CHILD_FLAG: "1", "PYTHONPATH": package_root + (
        os.pathsep + path if path else "")})
    os.makedirs(env["NUMBA_CACHE_DIR"], exist_ok=True)
    try:
        return subprocess.Popen(
            [sys.executable, "-c", _CHILD, types_function.__module__,
             dispatcher.py_func.__name__, types_function.__name__],
            env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL)
    except OSError:
        return None


def _in_cache(dispatcher, argument_types: tuple) -> bool:
    """True when the compiled-code cache holds ``dispatcher`` for ``argument_types`` (read
    from numba's cache index without loading the machine code)."""
    if argument_types in dispatcher.overloads:
        return True
    try:
        cache = dispatcher._cache
        key = cache._index_key(argument_types, dispatcher.targetctx.codegen())
        return cache._cache_file.load(key) is not None
    except (AttributeError, OSError, TypeError):
        return False


def _global(module, name: str, value_type):
    """The external global ``name`` (of ``value_type``) in ``module``, declared once."""
    variable = module.globals.get(name)
    if variable is None:
        variable = ir.GlobalVariable(module, value_type, name=name)
        variable.linkage = "external"
    return variable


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
            table = _global(builder.module, table_name, table_type)
            index = context.cast(builder, args[0], signature.args[0], types.intp)
            entry = builder.load(builder.gep(table, [ir.Constant(ir.IntType(32), 0), index]))
            with builder.if_then(cgutils.is_null(builder, entry), likely=False):
                context.call_conv.return_user_exc(builder, RuntimeError, (message,))
            _call_arrays(context, builder, signature.args[1:], args[1:],
                         lambda data: builder.call(entry, data))
            return context.get_dummy_value()

        typer.__name__ = self.name
        return intrinsic(typer)
