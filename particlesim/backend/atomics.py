"""Atomic read-modify-write for CPU kernels compiled with ``numba.njit(parallel=True)``.

Numba offers no atomics inside ``prange`` loops, so these intrinsics emit LLVM's
``atomicrmw`` directly. Like ``numba.cuda.atomic.add`` they return the *old* value,
which is what lets a kernel hand out slots (``slot = atomic_add(counter, cell, 1)``).
"""
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic


def _rmw_intrinsic(int_op, float_op):
    def impl(typingctx, ary, idx, val):
        if not isinstance(ary, types.Array) or ary.ndim != 1:
            return None
        if not isinstance(idx, types.Integer):
            return None
        dt = ary.dtype
        if isinstance(dt, types.Integer):
            op = int_op if dt.signed or int_op not in ("max", "min") else "u" + int_op
        elif isinstance(dt, types.Float) and float_op is not None:
            op = float_op
        else:
            return None
        sig = dt(ary, idx, val)

        def codegen(context, builder, signature, args):
            aryty, idxty, valty = signature.args
            ary_v, idx_v, val_v = args
            ary_s = context.make_array(aryty)(context, builder, ary_v)
            idx_v = context.cast(builder, idx_v, idxty, types.intp)
            ptr = cgutils.get_item_pointer(context, builder, aryty, ary_s, [idx_v])
            val_v = context.cast(builder, val_v, valty, aryty.dtype)
            return builder.atomic_rmw(op, ptr, val_v, "monotonic")

        return sig, codegen

    return intrinsic(impl)


#: ``old = atomic_add(array1d, index, value)``; integer or float arrays.
atomic_add = _rmw_intrinsic("add", "fadd")
#: ``old = atomic_max(array1d, index, value)``; integer arrays.
atomic_max = _rmw_intrinsic("max", None)
