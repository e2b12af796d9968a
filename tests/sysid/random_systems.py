"""Random MIMO systems for comparisons with SLICOT, covering the hard cases of subspace
identification: near-equal singular values at the chosen order (sigma_(n+1) / sigma_n up to
0.999) and graded systems (sigma_n / sigma_1 down to 1e-4).

A system of order 1-5 is built in modal form (real poles and complex pairs inside the unit
circle) with input gains that fall over up to four decades (graded) and simulated with process
and output noise of 1e-3 to 1e-1 of the unit input, 3000 samples, as in the issue that asked
for this comparison. It is then identified at an order
``n`` of 2-5 (``block_rows = n + 4``), chosen so that ``sigma_(n+1) / sigma_n`` falls in a
requested band: beyond the true order both are noise-level singular values, which cluster,
so an over-specified order gives the near-equal cases.
"""

from __future__ import annotations

import numpy as np

#: bands of sigma_(n+1) / sigma_n
RATIO_BANDS = ((0.0, 0.8), (0.8, 0.9), (0.9, 0.99), (0.99, 0.999))
ORDERS = (2, 3, 4, 5)


def _modal_poles(rng, n_modes):
    """Poles inside the unit circle: real ones and complex pairs (one entry per pair)."""
    poles, count = [], 0
    while count < n_modes:
        if rng.random() < 0.4 and count + 2 <= n_modes:
            poles.append(rng.uniform(0.5, 0.95) * np.exp(1j * rng.uniform(0.2, 2.5)))
            count += 2
        else:
            poles.append(complex(rng.uniform(-0.9, 0.95)))
            count += 1
    return poles


def random_data(rng, n_samples=3000):
    """``(u, y)`` shaped (n_samples, m), (n_samples, l) of a random graded system of order 1-5.

    Simulated in modal coordinates (the data do not depend on the state basis): a real mode
    ``x[k+1] = p x[k] + b u[k] + w[k]`` by ``lfilter``, a complex pair as one complex mode
    ``z[k+1] = p z[k] + ...`` whose real and imaginary parts are its two states.
    """
    from scipy.signal import lfilter

    m, l = int(rng.integers(1, 3)), int(rng.integers(1, 3))
    poles = _modal_poles(rng, int(rng.integers(1, 6)))
    noise = 10 ** rng.uniform(-3, -1)
    u = rng.normal(size=(n_samples, m))
    states = []
    gains = 10.0 ** (-rng.uniform(0, 4) * np.sort(rng.random(len(poles))))
    for pole, gain in zip(poles, gains):
        pair = pole.imag != 0
        drive = gain * u @ rng.normal(size=(m, 2 if pair else 1))
        drive = drive + noise * rng.normal(size=drive.shape)
        if pair:
            z = lfilter([0.0, 1.0], [1.0, -pole], drive[:, 0] + 1j * drive[:, 1])
            states += [z.real, z.imag]
        else:
            states.append(lfilter([0.0, 1.0], [1.0, -pole.real], drive[:, 0]))
    x = np.stack(states, axis=1)
    y = x @ rng.normal(size=(x.shape[1], l)) + u @ rng.normal(size=(m, l))
    return u, y + noise * rng.normal(size=y.shape)


def band_of(ratio):
    for index, (lo, hi) in enumerate(RATIO_BANDS):
        if lo <= ratio < hi:
            return index
    return None


def systems_in_bands(rng, per_band, singular_values, max_tries=20000):
    """``per_band`` data sets for each of :data:`RATIO_BANDS`: a list of ``(band, u, y, order,
    block_rows, sigma)``. ``singular_values(u, y, order, block_rows)`` gives the singular
    values with which the band is decided (SLICOT's, in the tests)."""
    found = {index: [] for index in range(len(RATIO_BANDS))}
    for _ in range(max_tries):
        if all(len(v) >= per_band for v in found.values()):
            break
        u, y = random_data(rng)
        for order in rng.permutation(ORDERS):
            order = int(order)
            sigma = singular_values(u, y, order, order + 4)
            band = band_of(sigma[order] / sigma[order - 1])
            if band is not None and len(found[band]) < per_band and sigma[order - 1] / sigma[0] >= 1e-4:
                found[band].append((band, u, y, order, order + 4, sigma))
                break
    return [item for index in sorted(found) for item in found[index]]
