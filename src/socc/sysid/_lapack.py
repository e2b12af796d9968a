"""LAPACK/BLAS routines callable from compiled kernels, through scipy's Cython exports.

Numba's own ``np.linalg`` wrappers copy to Fortran order and query workspaces on every call,
which at 20-80 rows costs more than the arithmetic. These are the bare routines of the
LAPACK scipy ships (32-bit integers, as ``scipy.linalg.cython_lapack`` declares them). They
are passed to the kernels as arguments, not captured as globals, so the kernels stay in
numba's on-disk cache (a captured pointer would change from process to process).

A C-ordered symmetric matrix is its own Fortran-ordered transpose: ``dpotrf`` with
``uplo='L'`` on a C array factors it as ``R'R`` with ``R`` in the C upper triangle.
"""

from __future__ import annotations

import ctypes
from types import SimpleNamespace

from numba.extending import get_cython_function_address

_P = ctypes.c_void_p


def _function(module, name, n_args):
    address = get_cython_function_address(f"scipy.linalg.cython_{module}", name)
    return ctypes.CFUNCTYPE(None, *([_P] * n_args))(address)


LAPACK = SimpleNamespace(
    dpotrf=_function("lapack", "dpotrf", 5),   # uplo, n, a, lda, info
    dtrsm=_function("blas", "dtrsm", 11),      # side, uplo, transa, diag, m, n, alpha, a, lda, b, ldb
    dsyrk=_function("blas", "dsyrk", 10),      # uplo, trans, n, k, alpha, a, lda, beta, c, ldc
)

