"""A software prefetch for compiled kernels: ``prefetch(array, index)`` asks the CPU to bring the
cache line of ``array[index]`` (1-D, contiguous) into its L2 cache, without waiting for it.

A batch kernel reads each pulse's samples (58 KB at 1820 samples x 4 channels) from memory
once; its first pass over them would wait for memory, so while it computes one pulse it
prefetches the next (LLVM's ``llvm.prefetch``, emitted as ``prefetcht1`` on x86).
"""

from __future__ import annotations

from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

__all__ = ["prefetch", "prefetch_part"]


@intrinsic
def prefetch(typingctx, array, index):
    """Prefetch (read, into L2) the cache line of ``array[index]``; no bounds check needed:
    a prefetch of an invalid address does nothing."""
    signature = types.void(array, index)

    def codegen(context, builder, sig, args):
        array_type = sig.args[0]
        view = context.make_array(array_type)(context, builder, args[0])
        pointer = cgutils.get_item_pointer(context, builder, array_type, view, [args[1]], wraparound=False)
        function_type = ir.FunctionType(ir.VoidType(), [pointer.type] + [ir.IntType(32)] * 3)
        name = "llvm.prefetch.p0" if getattr(pointer.type, "is_opaque", False) else "llvm.prefetch.p0i8"
        function = cgutils.get_or_insert_function(builder.module, function_type, name)
        constant = lambda value: ir.Constant(ir.IntType(32), value)
        builder.call(function, [pointer, constant(0), constant(2), constant(1)])  # read, L2, data
        return context.get_dummy_value()

    return signature, codegen


@njit(cache=True, nogil=True)
def prefetch_part(flat, part, n_parts):
    """Prefetch part ``part`` of ``n_parts`` of the 1-D array ``flat``, a cache line (8 float64) apart."""
    size = flat.shape[0]
    lo = (size * part // n_parts) // 8 * 8
    hi = size * (part + 1) // n_parts
    for i in range(lo, hi, 8):
        prefetch(flat, i)
