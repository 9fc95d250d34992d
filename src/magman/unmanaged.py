"""Array views without reference counting, for the compiled loops' hot paths.

Inside a numba function every array (and every view of one: ``x[m]``,
``work[0]``, an array taken out of a tuple, an array argument assigned to a
local) holds a reference on the buffer's *meminfo*, and numba increments and
decrements that count with an atomic instruction wherever it cannot prove
the pair redundant.  The batched closed loop (:mod:`magman.batch`) passes
tuples of dozens of arrays through a dozen functions per control tick, and
the plant's integrator takes views of its scratch array in every RK4 stage:
some 700 atomic operations a tick (measured with a debugger on the demo,
one member), which cost more than the arithmetic, and on several threads the
members' views of the same state arrays share those counters, so the cores
also fight over their cache lines.

:func:`unmanaged` returns the same array (same data, shape, strides, type)
with no meminfo: numba's increments and decrements of it are then no-ops (a
null test), and views of it are unmanaged too.  The result is computed by
the same instructions on the same numbers, so every bit is unchanged.

The caller must keep the arrays alive while the views are used: pass it only
arrays that outlive the compiled call (the arguments of the kernel, or
arrays the caller holds), never a temporary made inside the call, and never
return a view or store it in a container that outlives the call.
"""

from __future__ import annotations

from typing import Any

from numba.core import cgutils, types
from numba.extending import intrinsic

__all__ = ["unmanaged"]


def _accepts(ty: Any) -> bool:
    # arrays, and tuples (nested) of arrays and plain scalars: nothing else holds a meminfo
    if isinstance(ty, types.Array):
        return True
    if isinstance(ty, types.BaseTuple):
        return all(_accepts(t) for t in ty.types)
    return isinstance(ty, (types.Number, types.Boolean))


def _strip(context: Any, builder: Any, ty: Any, value: Any) -> Any:
    # the array struct with meminfo and parent set to null (tuples: element by element)
    if isinstance(ty, types.Array):
        ary = cgutils.create_struct_proxy(ty)(context, builder, value=value)
        ary.meminfo = cgutils.get_null_value(ary.meminfo.type)
        ary.parent = cgutils.get_null_value(ary.parent.type)
        return ary._getvalue()
    if isinstance(ty, types.BaseTuple):
        items = [_strip(context, builder, t, builder.extract_value(value, i))
                 for i, t in enumerate(ty.types)]
        return context.make_tuple(builder, ty, items)
    return value


@intrinsic
def unmanaged(typingctx: Any, a: Any) -> Any:  # pragma: no cover - compiled
    """``a`` (an array, or a tuple of arrays and scalars, nested) without reference counts.

    Numba only (call it inside ``@njit`` code).  The result has ``a``'s type
    and contents; its arrays carry no meminfo, so numba's reference counting
    of them (and of their views) does nothing.  ``a``'s buffers must stay
    alive, held by the caller, for as long as the result is used (see the
    module docstring).
    """
    if not _accepts(a):
        return None
    sig = a(a)

    def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
        # A returned value is a new reference to numba: with null meminfos there is
        # nothing to count, and the argument's own references are left untouched.
        return _strip(context, builder, signature.args[0], args[0])

    return sig, codegen
