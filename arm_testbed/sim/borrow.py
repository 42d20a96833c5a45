"""Borrowed array views for the compiled episode kernel: the same arrays without a reference count.

numba counts references to an array atomically (``NRT_incref``/``NRT_decref``, a locked
instruction each) whenever compiled code binds the array to a variable, and its pruning pass
leaves most of those pairs in place across the branches and loops of a tick: measured on the
arm, ≈ 0.25 µs of the law's 0.7 µs a tick and as much again in the sensing and actuation stages,
against ≈ 4.3 µs of physics. A view whose ``meminfo`` is NULL is skipped by both calls after a
null test, so :func:`borrowed` is applied once per block to every argument bundle of the block
(sim/kernel.py ``run_block``): the ticks then run on views that the caller's arrays keep alive for
the length of the call. Nothing is copied; the arithmetic, and so every bit, is unchanged.
"""

from __future__ import annotations

from numba import types
from numba.core import cgutils
from numba.extending import intrinsic


def _borrow_value(context, builder, ty, value):
    if isinstance(ty, types.Array):
        src = context.make_array(ty)(context, builder, value)
        dst = context.make_array(ty)(context, builder)
        for name in ("parent", "nitems", "itemsize", "data", "shape", "strides"):
            setattr(dst, name, getattr(src, name))
        dst.meminfo = cgutils.get_null_value(dst.meminfo.type)
        return dst._getvalue()
    if isinstance(ty, types.BaseTuple):
        out = cgutils.get_null_value(context.get_value_type(ty))
        for i, item in enumerate(ty):
            part = _borrow_value(context, builder, item, builder.extract_value(value, i))
            out = builder.insert_value(out, part, i)
        return out
    context.nrt.incref(builder, ty, value)  # anything else is passed on as itself
    return value


@intrinsic
def borrowed(typingctx, value):
    """``value`` (an array, or a tuple of arrays and tuples) as views without reference counts.

    The views must not outlive the arrays they come from: use them only inside the compiled call
    that received those arrays as arguments."""

    def codegen(context, builder, sig, args):
        return _borrow_value(context, builder, sig.args[0], args[0])

    return value(value), codegen
