"""identify(): physics and inverse estimators, detuning independence, calibration, statuses."""

import numpy as np
import pytest
from numpy.testing import assert_allclose

from socc import PulseBatch
from socc.cavity import Station, StationConfig, simulate_cavity
from socc.cavity.scenarios import records_to_batch
from socc.errors import IdentificationError
from socc.sysid import calibrate, identify, inverse_traces, physics_fit

TS = 1e-6
EXT = 888.0


def _drive(n_cav=1):
    f = np.r_[np.zeros(20), np.full(750, 24.0), np.full(650, 12.0), np.zeros(400)] + 0j
    return np.tile(f, (n_cav, 1))


def test_physics_fit_is_exact_on_noise_free_constant_cavity():
    forward = _drive(3)
    w12 = np.array([[880.0], [950.0], [1300.0]])
    dw = np.array([[0.0], [2 * np.pi * 80], [-2 * np.pi * 300]])
    probe = simulate_cavity(forward, w12, dw, EXT, TS)
    fit = physics_fit(probe, forward, TS)
    # the windowed equation is exact for ZOH signals: rounding and the 1e-10 ridge remain
    assert_allclose(fit["half_bandwidth"], w12[:, 0], rtol=1e-8)
    assert_allclose(fit["detuning"], dw[:, 0], atol=1e-6)
    assert_allclose(fit["drive_gain"].real / 2, EXT, rtol=1e-3)  # the trapezoidal gain is g (1 - (lambda Ts)^2 / 12)


def test_inverse_traces_follow_a_half_bandwidth_that_changes_within_the_pulse():
    forward = _drive()
    w12 = np.full(forward.shape, 900.0)
    w12[:, 1000:] = 1400.0  # a quench zone appears at 1000 us
    dw = 2 * np.pi * 150 * np.sin(np.linspace(0, 4, forward.shape[-1]))[None]
    probe = simulate_cavity(forward, w12, dw, EXT, TS)
    trace_w12, trace_dw = inverse_traces(probe, forward, TS, 2 * EXT)
    # away from the step (one window) the trace is the true value within 0.5 %
    assert_allclose(trace_w12[0, 200:980], 900.0, rtol=5e-3)
    assert_allclose(trace_w12[0, 1030:1400], 1400.0, rtol=5e-3)
    assert_allclose(trace_dw[0, 200:980], dw[0, 200:980], atol=0.01 * 2 * np.pi * 150 + 5)


@pytest.fixture(scope="module")
def lorentz_batch():
    """Piezo off at 20 MV/m: the detuning swings by about 400 Hz within the pulse; tuners +/-100 Hz."""
    rng = np.random.default_rng(5)
    config = StationConfig.tesla(16, rng, quench_limit=np.full(16, 45.0), piezo_efficiency=0.0,
                                 tuner_offset_hz=100.0)
    station = Station(config, rng)
    records = [station.step(np.full(16, 20.0)) for _ in range(9)]
    truth = np.stack([r.half_bandwidth_hz for r in records[3:]])
    return records_to_batch(records[3:], config), truth


def test_detuning_swing_does_not_bias_physics_and_inverse(lorentz_batch):
    batch, truth = lorentz_batch
    swing = identify(batch, "inverse", keep_traces=True).extra["detuning_trace"][..., 100:1400] / (2 * np.pi)
    assert np.nanmean(np.nanmax(swing, -1) - np.nanmin(swing, -1)) > 350
    for method in ("physics", "inverse"):
        error = identify(batch, method).half_bandwidth / (2 * np.pi) - truth
        assert np.max(np.abs(error)) < 0.5, method


def test_noise_free_swing_leaves_only_the_window_bias():
    """The trapezoidal window equation keeps the drive gain constant while the detuning moves;
    the plain form was biased by up to 0.25 Hz here. What is left grows with the window^2."""
    rng = np.random.default_rng(5)
    config = StationConfig.tesla(16, rng, quench_limit=np.full(16, 45.0), piezo_efficiency=0.0,
                                 tuner_offset_hz=100.0, probe_noise=0.0, forward_noise=0.0)
    station = Station(config, rng)
    records = [station.step(np.full(16, 20.0)) for _ in range(5)][3:]
    truth = np.stack([r.half_bandwidth_hz for r in records])
    batch = records_to_batch(records, config)
    for method in ("physics", "inverse"):
        error = identify(batch, method, fits=False).half_bandwidth / (2 * np.pi) - truth
        assert np.max(np.abs(error)) < 0.06, method
        short = identify(batch, method, fits=False, window=16).half_bandwidth / (2 * np.pi) - truth
        assert np.max(np.abs(short)) < 0.3 * np.max(np.abs(error)), method


def test_constant_coefficient_models_are_biased_by_the_same_pulses(lorentz_batch):
    batch, truth = lorentz_batch
    physics = np.abs(np.mean(identify(batch, "physics").half_bandwidth / (2 * np.pi) - truth))
    greybox = np.abs(np.mean(identify(batch.select(slice(0, 2)), "greybox").half_bandwidth / (2 * np.pi)
                             - truth[:2]))
    assert greybox > 10 * max(physics, 0.5)


def test_calibration_recovers_mixed_forward_and_reflected(rng):
    forward = _drive(2)
    dw = 2 * np.pi * np.array([[40.0], [-120.0]])
    probe = simulate_cavity(forward, 900.0, dw, EXT, TS)
    reflected = probe - forward
    # couplers with gain, rotation and 10 % directivity leakage
    fm = (0.8 * np.exp(0.7j)) * forward + (0.1 * np.exp(-0.3j)) * reflected
    rm = (0.05 * np.exp(1.1j)) * forward + (1.3 * np.exp(-0.4j)) * reflected
    noise = 1e-4 * 24
    probe_m = probe + noise * (rng.normal(size=probe.shape) + 1j * rng.normal(size=probe.shape))
    cal = calibrate(probe_m, fm, rm, TS, external_half_bandwidth=EXT)
    f_cal, r_cal = cal.apply(fm, rm)
    # 1e-4 probe noise leaves the coefficients within 0.5 %
    assert np.max(np.abs(f_cal - forward)) < 5e-3 * 24
    assert np.all(cal.residual < 1e-3)
    good = physics_fit(probe_m, f_cal, TS)["half_bandwidth"]
    assert_allclose(good, 900.0, rtol=2e-3)


def test_the_stored_energy_fit_finds_the_coefficients_from_a_wrong_start(rng):
    from socc.sysid.calibration import rf_windows
    from socc.sysid.energy_calibration import energy_refine

    forward = _drive(2)
    dw = 2 * np.pi * np.array([[40.0], [-120.0]])
    probe = simulate_cavity(forward, EXT, dw, EXT, TS)   # Q0 >> Qext: w12 = w12ext
    reflected = probe - forward
    true = [(0.8 * np.exp(0.7j), 0.1 * np.exp(-0.3j)), (0.05 * np.exp(1.1j), 1.3 * np.exp(-0.4j))]
    fm = true[0][0] * forward + true[0][1] * reflected
    rm = true[1][0] * forward + true[1][1] * reflected
    inverse = np.linalg.inv(np.array(true))            # F = a Fm + b Rm, R = c Fm + d Rm
    on, decay = rf_windows(fm)
    wrong = [np.full(2, inverse[0, 0] * 1.1), np.full(2, inverse[0, 1] + 0.05), np.full(2, inverse[1, 0] - 0.05j),
             np.full(2, inverse[1, 1] * 0.9)]
    a, b, c, d, ok = energy_refine(probe, fm, rm, TS, wrong, on, decay, np.full(2, EXT), guard=30)
    assert ok.all()
    # the derivative of |V|^2 is a Savitzky-Golay estimate (exact for cubics only): 1e-3 remains
    for found, want in zip((a, b, c, d), inverse.ravel()):
        assert_allclose(found, want, rtol=2e-3, atol=2e-3)
    f_cal = a[:, None] * fm + b[:, None] * rm
    assert_allclose(physics_fit(probe, f_cal, TS)["half_bandwidth"], EXT, rtol=2e-3)


def test_statuses_for_bad_pulses_and_the_rest_is_scored(rng):
    forward = _drive(1)[None].repeat(5, axis=0)
    probe = simulate_cavity(forward, 900.0, 0.0, EXT, TS)
    probe = probe + 1e-3 * rng.normal(size=probe.shape)
    probe[1, 0, 500] = np.nan
    probe[2, 0, 600:700] = probe[2, 0, 600:700].real.clip(max=20.0) + 1j * probe[2, 0, 600:700].imag
    probe[2, 0].real[probe[2, 0].real > 20.0] = 20.0  # ADC saturation on I
    forward[3] = 0.0
    probe[3] = 1e-3 * rng.normal(size=probe[3].shape)
    batch = PulseBatch(forward, probe, sample_rate_hz=1e6)
    result = identify(batch, "physics")
    assert result.status[:, 0].tolist() == ["ok", "invalid", "invalid", "no-rf", "ok"]
    assert np.isnan(result.half_bandwidth[1:4]).all()
    assert_allclose(result.half_bandwidth[[0, 4], 0], 900.0, rtol=2e-3)


def test_subspace_identification_gives_the_papers_fit_pattern():
    rng = np.random.default_rng(2)
    config = StationConfig.tesla(4, rng)
    station = Station(config, rng)
    records = [station.step(0.85 * config.quench_limit) for _ in range(3)]
    result = identify(records_to_batch(records, config), "subspace")
    assert np.all(result.status == "ok")
    # in-phase channel well identified, quadrature much worse (paper section III.F)
    assert np.nanmean(result.fit_prediction[..., 0]) > 95
    assert np.nanmean(result.fit_prediction[..., 0]) > np.nanmean(result.fit_prediction[..., 1])
    assert result.extra["model"].A.shape == (3, 4, 2, 2)


def test_unknown_method_and_wrong_type_are_refused():
    with pytest.raises(IdentificationError, match="unknown method"):
        identify(PulseBatch(np.ones((1, 200)), np.ones((1, 200)), sample_rate_hz=1e6), "magic")
    with pytest.raises(IdentificationError, match="needs a PulseBatch"):
        identify(np.ones((1, 200)))


def test_real_flash_pulse_after_calibration(shared_data):
    data = np.load(shared_data / "flash2008" / "flash2008_8cav_pulse.npz")
    batch = PulseBatch(data["Vfor"].T[None], data["Vc"].T[None], reflected=data["Vref"].T[None],
                       sample_rate_hz=float(data["fs"]))
    physics = identify(batch, "physics") .half_bandwidth[0] / (2 * np.pi)
    raw = identify(batch, "physics", calibration=False).half_bandwidth[0] / (2 * np.pi)
    # the plain decay fit of each cavity (no forward signal needed): 216-230 Hz
    probe, ts = data["Vc"].T, 1.0 / float(data["fs"])
    decay = slice(int(data["flattop_end_idx"]) + 20, probe.shape[1] - 5)
    z = np.sum(np.conj(probe[:, decay][:, :-1]) * probe[:, decay][:, 1:], -1) / np.sum(
        np.abs(probe[:, decay][:, :-1]) ** 2, -1)
    reference = -np.log(z).real / ts / (2 * np.pi)
    # after the stored-energy calibration: within 3 Hz on average, every cavity within 8 Hz
    assert np.mean(np.abs(physics - reference)) <= 3.0, physics - reference
    assert np.max(np.abs(physics - reference)) <= 8.0, physics - reference
    assert np.ptp(raw) > 2 * np.ptp(physics)   # uncalibrated signals scatter far wider (130-340 Hz)


def test_real_processed_pulse_matches_the_reference_traces(shared_data):
    data = np.load(shared_data / "flash2008" / "cavid_beam_pulse.npz")
    drive = data["vd"] + data["vdbeam"]
    trace_w12, trace_dw = inverse_traces(data["vc"][None], drive[None], 1e-6, 2 * float(data["halfbw_decay"]))
    span = slice(150, 1250)
    # half bandwidth within 3 % of LLRFLibsPy's reference trace; detuning equal with the
    # opposite sign convention (LLRFLibsPy: dw = w_RF - w_cavity)
    assert np.nanmedian(np.abs(trace_w12[0, span] / data["wh_pul"][span] - 1)) < 0.03
    assert np.nanmedian(np.abs(trace_dw[0, span] + data["dw_pul"][span])) < 2 * np.pi * 15


def test_real_processed_pulse_the_beam_as_a_known_input(shared_data):
    """The processed 2023 pulse with beam: its bunch train (where the beam drive exceeds 3,000)
    given to physics_fit as a known input brings the half bandwidth from 6.5 % above the decay's
    to within 2 % of it, and the drive gain to 2 x the decay half bandwidth (real, within 1 %)."""
    data = np.load(shared_data / "flash2008" / "cavid_beam_pulse.npz")
    beam_drive, decay = data["vdbeam"], float(data["halfbw_decay"])
    train = np.abs(beam_drive) > 3000
    current = np.where(train, np.abs(beam_drive), 0.0)     # in the drive's units: h = -g e^{j phi}
    gain = -2 * decay * np.exp(1j * np.angle(np.sum(beam_drive[train])))
    blind = physics_fit(data["vc"], data["vd"], 1e-6)
    known = physics_fit(data["vc"], data["vd"], 1e-6, beam=current, beam_gain=np.array(gain))
    assert float(blind["half_bandwidth"]) / decay - 1 > 0.05
    assert abs(float(known["half_bandwidth"]) / decay - 1) < 0.02
    assert abs(complex(known["drive_gain"]) / (2 * decay) - 1) < 0.015


def test_inverse_pulse_values_are_the_power_weighted_means_of_its_traces(lorentz_batch):
    """Means over the trace samples k = half + 4 i, the same with or without kept traces."""
    from socc.sysid.physics import default_window
    from socc.sysid.pulse_status import scan_pulses

    batch = lorentz_batch[0].select(slice(0, 2))
    result = identify(batch, "inverse", keep_traces=True)
    quick = identify(batch, "inverse")
    assert_allclose(quick.half_bandwidth, result.half_bandwidth, rtol=1e-12)
    assert_allclose(quick.detuning, result.detuning, rtol=1e-12)
    trace = result.extra["half_bandwidth_trace"]
    start, stop = scan_pulses(batch.probe, batch.forward)[4:6]
    k = np.arange(batch.n_samples)
    half = default_window(1 / batch.sample_time) // 2
    on = (k >= start[..., None]) & (k < stop[..., None]) & np.isfinite(trace) & ((k - half) % 4 == 0)
    weight = np.where(on, np.abs(batch.probe) ** 2, 0.0)
    expected = np.sum(np.nan_to_num(trace) * weight, -1) / weight.sum(-1)
    assert_allclose(result.half_bandwidth, expected, rtol=1e-9)
    late = on & ((k + 1 - start[..., None]) > 0.75 * (stop - start)[..., None])
    weight_late = np.where(late, weight, 0.0)
    expected_late = np.sum(np.nan_to_num(trace) * weight_late, -1) / weight_late.sum(-1)
    assert_allclose(result.extra["half_bandwidth_late"], expected_late, rtol=1e-9)


def test_subspace_detuning_has_the_sign_of_the_cavity(rng):
    """Noise-free cavity, order 2 is exact: |dw| from the eigenvalues, its sign from the
    rotation sense of C A C^-1 in the I/Q basis, for either sign of the detuning."""
    n = 1820
    forward = np.tile(np.r_[np.zeros(20), np.full(n - 420, 24.0), np.zeros(400)] + 0j, (2, 1))
    forward[:, 20:n - 400] *= 1 + 0.1 * (rng.normal(size=(2, n - 420)) + 1j * rng.normal(size=(2, n - 420)))
    w12 = np.array([[900.0], [900.0]])
    dw = np.array([[2 * np.pi * 150], [-2 * np.pi * 150]])
    probe = simulate_cavity(forward, w12, dw, EXT, TS)
    batch = PulseBatch(forward[None], probe[None], sample_rate_hz=1 / TS)
    result = identify(batch, "subspace", calibration=False, fits=False)
    assert np.sign(result.detuning[0]).tolist() == [1.0, -1.0]
    # block means of a ZOH-driven cavity are not exactly a ZOH system: a few percent
    assert_allclose(np.abs(result.detuning[0]), 2 * np.pi * 150, rtol=0.05)


@pytest.mark.parametrize("call, text", [
    (lambda p, f: physics_fit(p, f[:200], 1e-6), "must match"),
    (lambda p, f: physics_fit(p[:0], f[:0], 1e-6), "holds no samples"),
    (lambda p, f: physics_fit(p, f, 1e-6, window=0), "window must be an integer"),
    (lambda p, f: physics_fit(p, f, -1e-6), "sample_time must be a positive"),
    (lambda p, f: inverse_traces(p, f, 1e-6, 2000.0, window=1), "window must be an integer"),
    (lambda p, f: inverse_traces(np.stack([p, p]), np.stack([f, f]), 1e-6, [1.0, 2.0, 3.0]), "drive_gain shaped"),
])
def test_physics_estimators_name_bad_arguments(call, text):
    """Mismatched waveforms used to be read past the shorter one's end."""
    probe = np.exp(-np.arange(300) / 200.0) + 0j
    with pytest.raises(IdentificationError, match=text):
        call(probe, np.ones(300, complex))


def test_identify_names_a_drive_gain_of_the_wrong_shape(lorentz_batch):
    batch = lorentz_batch[0].select(slice(0, 1))
    with pytest.raises(IdentificationError, match="drive_gain shaped"):
        identify(batch, "inverse", drive_gain=[1.0, 2.0, 3.0])


def test_the_identify_function_does_not_hide_a_module():
    """Regression: `socc.sysid.identify` was both a function and a module."""
    import importlib

    import socc.sysid

    assert callable(socc.sysid.identify)
    assert importlib.import_module("socc.sysid.identification").identify is socc.sysid.identify
