"""Cross-check of one cavity step against PSI's llrflibs (``sim_scav_step``)."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from socc.cavity import TESLA, simulate_cavity

rf_sim = pytest.importorskip("llrflibs.rf_sim", reason="llrflibs is a bench extra: pip install llrflibs")


def _llrflibs_run(forward, half_bw, detuning, ts, beta):
    vc = 0j
    out = [vc]
    for f in forward[:-1]:
        ok, vc, _, _, _ = rf_sim.sim_scav_step(half_bw, detuning, detuning, f, 0.0, vc, ts, beta=beta)
        assert ok
        out.append(vc)
    return np.array(out)


@pytest.mark.parametrize("detuning_hz", [0.0, 150.0])
def test_single_cavity_step_agrees_with_llrflibs(detuning_hz):
    w12, ext = TESLA.half_bandwidth, TESLA.external_half_bandwidth
    beta = TESLA.intrinsic_q / TESLA.external_q
    dw = 2 * np.pi * detuning_hz
    forward = np.r_[np.full(750, 24.0 + 0j), np.full(650, 12.0 + 0j), np.zeros(400)]
    ours = simulate_cavity(forward, w12, dw, ext, 1e-6)
    theirs = _llrflibs_run(forward, w12, dw, 1e-6, beta)
    # llrflibs integrates with the forward Euler rule, socc exactly; they differ by
    # O(w12 Ts) ~ 1e-3 relative at 1 MHz (and the difference shrinks with Ts)
    assert_allclose(ours, theirs, rtol=0, atol=2e-3 * 24)
    fine_ours = simulate_cavity(np.repeat(forward, 10), w12, dw, ext, 1e-7)[::10]
    fine_theirs = _llrflibs_run(np.repeat(forward, 10), w12, dw, 1e-7, beta)[::10]
    assert np.abs(fine_ours - fine_theirs).max() < 0.2 * np.abs(ours - theirs).max()
