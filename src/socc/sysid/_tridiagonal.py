"""Compiled eigenvalues of a small symmetric tridiagonal matrix: root-free QL.

The Pal-Walker-Kahan iteration of LAPACK ``dsterf`` (its QL branch), on the squared
off-diagonal. Its cost at 20 x 20 is the latency of each step's chain ``p -> r -> c -> gamma
-> p``, which in ``dsterf`` holds two divisions (``c = p / r`` and ``p = gamma^2 / c``).
Here the step is the same recurrence written with one division on the chain:

    num = p (alpha - sigma) - e_i gamma_old,   gamma = num / r,   p_new = num^2 / (r p)

(``gamma^2 / c = (num / r)^2 r / p``). ``1 / r`` and ``1 / (r p)`` start together from
``p``, which shortens the step's dependency chain; the shift is taken from the squared
off-diagonal directly (the speed against ``dsterf``: docs/benchmarks.md). The matrix is first scaled by a power
of two (exact) to a largest entry near 1, so ``r p`` stays in range. Checked against LAPACK
in ``tests/sysid/test_kernels.py``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

_EPS2 = 2.0 ** -106  # (unit roundoff)^2: the split test on squared off-diagonals


@njit(cache=True, nogil=True, inline="always")
def _eig_2(a, b, c):
    """Eigenvalues of ``[[a, b], [b, c]]`` as LAPACK ``dlae2`` (no overflow, accurate small one)."""
    sm, adf, ab = a + c, abs(a - c), abs(b + b)
    acmx, acmn = (a, c) if abs(a) > abs(c) else (c, a)
    if adf > ab:
        rt = adf * np.sqrt(1.0 + (ab / adf) ** 2)
    elif adf < ab:
        rt = ab * np.sqrt(1.0 + (adf / ab) ** 2)
    else:
        rt = ab * np.sqrt(2.0)
    if sm == 0.0:
        return 0.5 * rt, -0.5 * rt
    rt1 = 0.5 * (sm - rt) if sm < 0.0 else 0.5 * (sm + rt)
    return rt1, (acmx / rt1) * acmn - (b / rt1) * b


@njit(cache=True, nogil=True, inline="always")
def _negligible(e, d, i):
    return e[i] <= _EPS2 * abs(d[i] * d[i + 1])


@njit(cache=True, nogil=True)
def _ql(d, e, max_sweeps):
    """Root-free QL on diagonal ``d`` and squared off-diagonal ``e``, in place (unsorted
    eigenvalues in ``d``). False if ``max_sweeps`` were not enough."""
    n = d.shape[0]
    sweeps = 0
    first = 0
    while first < n:  # the next unreduced block [l, lend]
        if first > 0:
            e[first - 1] = 0.0
        lend = n - 1
        for i in range(first, n - 1):
            if _negligible(e, d, i):
                e[i] = 0.0
                lend = i
                break
        l = first
        first = lend + 1
        while l < lend:
            m = lend
            for i in range(l, lend):
                if _negligible(e, d, i):
                    e[i] = 0.0
                    m = i
                    break
            if m == l:
                l += 1
                continue
            if m == l + 1:
                d[l], d[l + 1] = _eig_2(d[l], np.sqrt(e[l]), d[l + 1])
                e[l] = 0.0
                l += 2
                continue
            if sweeps == max_sweeps:
                return False
            sweeps += 1
            # the shift: the eigenvalue of the leading 2 x 2 nearest d[l], from the squared
            # off-diagonal directly (LAPACK's form with sqrt(e), hypot and two divisions is
            # the same number; this one has half the latency, and the scaling keeps it in range)
            half = 0.5 * (d[l + 1] - d[l])
            r = np.sqrt(half * half + e[l])
            sigma = d[l] - e[l] / (half + (r if half >= 0 else -r))
            c, s = 1.0, 0.0
            gamma = d[m] - sigma
            p = gamma * gamma
            for i in range(m - 1, l - 1, -1):
                bb = e[i]
                r = p + bb
                if i != m - 1:
                    e[i + 1] = s * r
                old_c = c
                inverse = 1.0 / r
                c = p * inverse
                s = bb * inverse
                alpha = d[i]
                num = p * (alpha - sigma) - bb * gamma
                new_gamma = num * inverse
                d[i + 1] = gamma + (alpha - new_gamma)
                gamma = new_gamma
                p = (num * num) / (r * p) if p != 0.0 else old_c * bb
            e[l] = s * p
            d[l] = sigma + gamma
    return True


@njit(cache=True, nogil=True)
def tridiagonal_eigenvalues(d, e, out):
    """Eigenvalues, descending into ``out (n,)``, of the symmetric tridiagonal matrix with
    diagonal ``d (n,)`` and off-diagonal ``e[:n - 1]`` (both overwritten). Returns False,
    with ``out`` NaN, for non-finite entries or when the iteration does not converge
    (30 sweeps per eigenvalue, LAPACK's limit)."""
    n = d.shape[0]
    largest = 0.0
    for i in range(n):
        largest = max(largest, abs(d[i]))
    for i in range(n - 1):
        largest = max(largest, abs(e[i]))
    ok = np.isfinite(largest)
    if ok and largest > 0.0:
        exponent = math.frexp(largest)[1]  # scaled by 2^-exponent (exact): largest entry in [0.5, 1)
        # one multiplication per entry (ldexp is a library call), except at the ends of the
        # floating-point range, where 2^-exponent is not a number
        fast = abs(exponent) < 1000
        down, up = (math.ldexp(1.0, -exponent), math.ldexp(1.0, exponent)) if fast else (1.0, 1.0)
        for i in range(n):
            d[i] = d[i] * down if fast else math.ldexp(d[i], -exponent)
        for i in range(n - 1):
            e[i] = (e[i] * down if fast else math.ldexp(e[i], -exponent)) ** 2
        ok = _ql(d, e, 30 * n)
        for i in range(n):
            d[i] = d[i] * up if fast else math.ldexp(d[i], exponent)
    if not ok:
        out[:] = np.nan
        return False
    for i in range(n):  # insertion sort, descending
        value = d[i]
        j = i
        while j > 0 and out[j - 1] < value:
            out[j] = out[j - 1]
            j -= 1
        out[j] = value
    return True
