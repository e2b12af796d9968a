"""Identification speed and accuracy against SLICOT (ctrlsys), SIPPY, nfoursid and llrflibs.

Run: python benchmarks/bench_sysid.py        (about two minutes; single-threaded BLAS)

Data: simulated 32-cavity station pulses, 1820 samples at 1 MHz, probe and forward noise 1e-3
of full scale, seeds the tests never use.
"""

from __future__ import annotations

import time

from _report import single_thread, threads, write_section

single_thread()

import numpy as np  # noqa: E402

from socc.cavity import Station, StationConfig  # noqa: E402
from socc.cavity.scenarios import records_to_batch  # noqa: E402
from socc.sysid import identify, moesp, physics_fit  # noqa: E402
from socc.sysid._gram import first_block_row  # noqa: E402

BLOCK_ROWS, ORDER = 10, 2


def station_pulses(n_pulses, seed=9001, noise=1e-3):
    rng = np.random.default_rng(seed)
    config = StationConfig.tesla(32, rng, probe_noise=noise, forward_noise=noise)
    station = Station(config, rng)
    records = [station.step(0.85 * config.quench_limit) for _ in range(n_pulses + 2)][2:]
    truth = np.stack([r.half_bandwidth_hz for r in records])
    return records_to_batch(records, config), truth


def _interleaved_rates(runs, rounds=5):
    """Best rate of each ``name: (function, count)``, measured round-robin so that every entry
    sees the same machine load (a shared VM slows down for seconds at a time)."""
    for function, _ in runs.values():
        function()  # warm-up
    best = {name: np.inf for name in runs}
    for _ in range(rounds):
        for name, (function, _) in runs.items():
            start = time.perf_counter()
            function()
            best[name] = min(best[name], time.perf_counter() - start)
    return {name: count / best[name] for name, (_, count) in runs.items()}


def _rate(function, count, repeat=3):
    function()  # warm-up (numba compilation, allocator)
    best = np.inf
    for _ in range(repeat):
        start = time.perf_counter()
        function()
        best = min(best, time.perf_counter() - start)
    return count / best, best


def subspace_rows(batch):
    u = np.stack([batch.forward.real, batch.forward.imag], axis=-2).reshape(-1, 2, batch.n_samples)
    y = np.stack([batch.probe.real, batch.probe.imag], axis=-2).reshape(-1, 2, batch.n_samples)
    n = u.shape[0]

    def socc_run(**kw):
        out = []
        for s in range(0, n, 64):
            out.append(moesp(u[s:s + 64], y[s:s + 64], order=ORDER, block_rows=BLOCK_ROWS, sample_time=1e-6, **kw))
        return out

    runs = {"socc_ac": (lambda: socc_run(input_matrices=False), n),
            "socc_lean": (lambda: socc_run(input_matrices=False, all_singular_values=False), n),
            "socc_all": (lambda: socc_run(), n),
            # the lagged products alone (the Gram matrix's first block row): the part at the FMA limit
            "socc_products": (lambda: [first_block_row(u[s:s + 64], y[s:s + 64], 2 * BLOCK_ROWS)
                                       for s in range(0, n, 64)], n)}
    ours = np.concatenate([m.eigenvalues() for m in socc_run(input_matrices=False)])
    result = {}
    try:
        import ctrlsys
    except ImportError:
        ctrlsys = None
    if ctrlsys is None:
        result.update(_interleaved_rates(runs))
    else:
        m_sub = min(n, 300)
        uf = [np.asfortranarray(u[i].T) for i in range(m_sub)]
        yf = [np.asfortranarray(y[i].T) for i in range(m_sub)]

        def slicot(job, jobck):
            eig = []
            for i in range(m_sub):
                _, r, _, _, info = ctrlsys.ib01ad("M", "C", "N", "O", "N", "N", BLOCK_ROWS, 2, 2, uf[i], yf[i], 0.0, -1.0)
                out = ctrlsys.ib01bd("C", job, jobck, BLOCK_ROWS, ORDER, 2, 2, batch.n_samples, r, 0.0)
                eig.append(np.linalg.eigvals(out[0]))
            return eig

        runs["slicot_ac"] = (lambda: slicot("C", "N"), m_sub)
        runs["slicot_all"] = (lambda: slicot("A", "K"), m_sub)
        result.update(_interleaved_rates(runs))
        theirs = np.log(np.array(slicot("C", "N")).astype(complex)) / 1e-6
        theirs = np.sort_complex(theirs)
        mine = np.sort_complex(ours[:m_sub])
        result["eig_error"] = float(np.max(np.abs(mine - theirs) / np.abs(theirs)))
    try:
        import pandas as pd
        from nfoursid.nfoursid import NFourSID

        def nfour():
            for i in range(2):
                frame = pd.DataFrame({"u0": u[i, 0], "u1": u[i, 1], "y0": y[i, 0], "y1": y[i, 1]})
                model = NFourSID(frame, output_columns=["y0", "y1"], input_columns=["u0", "u1"],
                                 num_block_rows=BLOCK_ROWS)
                model.subspace_identification()
                model.system_identification(rank=ORDER)

        result["nfoursid"], _ = _rate(nfour, 2, repeat=1)
    except ImportError:
        pass
    try:
        from sippy_unipi import system_identification

        def sippy():
            for i in range(5):
                system_identification(y[i], u[i], "N4SID", SS_fixed_order=ORDER, SS_f=BLOCK_ROWS, SS_p=BLOCK_ROWS)

        result["sippy"], _ = _rate(sippy, 5, repeat=1)
    except ImportError:
        pass
    return result


def physics_rows(batch, truth):
    p = batch.probe.astype(np.complex64)
    f = batch.forward.astype(np.complex64)
    n = p.shape[0] * p.shape[1]
    rate, _ = _rate(lambda: physics_fit(p, f, batch.sample_time), n, repeat=15)
    with threads(2) as count:
        rate2, _ = _rate(lambda: physics_fit(p, f, batch.sample_time), n, repeat=15)
    fit = physics_fit(p, f, batch.sample_time)
    error = fit["half_bandwidth"] / (2 * np.pi) - truth
    out = {"physics_rate": rate, "physics_rate_2": rate2 if count == 2 else float("nan"),
           "physics_bias": float(np.mean(error)),
           "physics_spread": float(np.mean(np.std(error, axis=0)))}
    inv = identify(batch, "inverse")
    err_inv = inv.half_bandwidth / (2 * np.pi) - truth
    out["inverse_bias"], out["inverse_spread"] = float(np.mean(err_inv)), float(np.mean(np.std(err_inv, axis=0)))
    sub = identify(batch, "subspace")
    err_sub = sub.half_bandwidth / (2 * np.pi) - truth
    out["subspace_bias"], out["subspace_spread"] = float(np.nanmean(err_sub)), float(np.nanmean(np.nanstd(err_sub, axis=0)))
    try:
        from llrflibs.rf_sysid import cav_par_pulse, half_bw_decay
    except ImportError:
        return out
    t = StationConfig.tesla(1).timing
    decay = (t.flattop_end + 5, batch.n_samples - 5)
    amp = np.abs(batch.probe)
    m = min(p.shape[0], 10)

    def decay_fit():
        return np.array([[half_bw_decay(amp[i, c], decay[0], decay[1], batch.sample_time)[1]
                          for c in range(batch.n_cavities)] for i in range(m)])

    out["llrf_decay_rate"], _ = _rate(decay_fit, m * batch.n_cavities, repeat=1)
    err_decay = decay_fit() / (2 * np.pi) - truth[:m]
    out["llrf_decay_bias"], out["llrf_decay_spread"] = float(np.mean(err_decay)), float(np.mean(np.std(err_decay, axis=0)))

    def intra():
        for i in range(m):
            for c in range(batch.n_cavities):
                cav_par_pulse(batch.probe[i, c], batch.forward[i, c], 2 * np.pi * 141.0, batch.sample_time)

    out["llrf_pulse_rate"], _ = _rate(intra, m * batch.n_cavities, repeat=1)
    return out


def lorentz_bias():
    """Half-bandwidth error of every method on pulses with a ~400 Hz Lorentz-force swing."""
    rng = np.random.default_rng(9101)
    config = StationConfig.tesla(16, rng, quench_limit=np.full(16, 45.0), piezo_efficiency=0.0, tuner_offset_hz=100.0)
    station = Station(config, rng)
    records = [station.step(np.full(16, 20.0)) for _ in range(13)][3:]
    truth = np.stack([r.half_bandwidth_hz for r in records])
    batch = records_to_batch(records, config)
    swing = identify(batch, "inverse", keep_traces=True).extra["detuning_trace"][..., 100:1400] / (2 * np.pi)
    rows = {"swing": float(np.nanmean(np.nanmax(swing, -1) - np.nanmin(swing, -1)))}
    for method in ("physics", "inverse", "greybox", "subspace"):
        sub = batch.select(slice(0, 3)) if method == "greybox" else batch
        error = identify(sub, method, fits=False).half_bandwidth / (2 * np.pi) - truth[: sub.n_pulses]
        rows[method] = (float(np.nanmean(error)), float(np.nanmax(np.abs(error))))
    return rows


def station_latency(batch):
    """ms per station pulse: estimates only on 1 and on 2 threads, and with the fits (1 thread)."""
    one = batch.select(0)
    rows = {}
    from socc.detect import Detector

    detector = Detector(reference_pulses=min(50, batch.n_pulses)).fit(batch)
    methods = ("physics", "inverse", "subspace", "detector")
    quick_run = lambda method: ((lambda: detector.decide(one)) if method == "detector"
                                else (lambda: identify(one, method, fits=False)))
    # round-robin over the methods, many rounds: a slow spell of the VM then hits all of them
    quick = _interleaved_rates({m: (quick_run(m), 1) for m in methods}, rounds=40)
    with threads(2) as count:
        quick2 = _interleaved_rates({m: (quick_run(m), 1) for m in methods}, rounds=40)
    full = _interleaved_rates({m: ((lambda m=m: identify(one, m)), 1) for m in methods[:3]}, rounds=5)
    for method in methods:
        rows["detector (physics features + decision)" if method == "detector" else method] = (
            1e3 / quick[method], 1e3 / quick2[method] if count == 2 else float("nan"),
            1e3 / full[method] if method in full else float("nan"))
    return rows


def main():
    batch, truth = station_pulses(40)
    sub = subspace_rows(batch.select(slice(0, 16)))
    phys = physics_rows(batch, truth)
    latency = station_latency(batch)
    lfd = lorentz_bias()
    ratio = lambda ours, key: f"{ours / sub[key]:.1f}x" if key in sub else "n/a"
    lines = [
        "## Identification (`benchmarks/bench_sysid.py`)",
        "",
        "Subspace identification on raw 1820-sample cavity pulses (2 inputs, 2 outputs, order 2,",
        "10 block rows), pulses per second on one core; socc and SLICOT are timed in turn, five rounds,",
        "best of each, so that both see the same machine load:",
        "",
        "| implementation | what | pulses/s | vs SLICOT |",
        "| --- | --- | ---: | ---: |",
        f"| socc `moesp` (batched) | A, C, all singular values | {sub['socc_ac']:,.0f} | {ratio(sub['socc_ac'], 'slicot_ac')} |",
        f"| socc `moesp` (batched), `all_singular_values=False` | A, C, leading singular values (the eigenvalues a monitor needs) | {sub['socc_lean']:,.0f} | {ratio(sub['socc_lean'], 'slicot_ac')} |",
        f"| socc `moesp` (batched) | A, B, C, D, covariances, K | {sub['socc_all']:,.0f} | {ratio(sub['socc_all'], 'slicot_all')} |",
    ]
    if "slicot_ac" in sub:
        lines += [
            f"| SLICOT IB01AD+IB01BD (ctrlsys), METH=M/C, ALG=C | A, C, all singular values | {sub['slicot_ac']:,.0f} | 1.0x |",
            f"| SLICOT IB01AD+IB01BD (ctrlsys), JOB=A, JOBCK=K | A, B, C, D, K | {sub['slicot_all']:,.0f} | 1.0x |",
        ]
    if "sippy" in sub:
        lines.append(f"| SIPPY `N4SID` | A, B, C, D, K | {sub['sippy']:,.1f} | |")
    if "nfoursid" in sub:
        lines.append(f"| nfoursid | A, B, C, D, K | {sub['nfoursid']:,.1f} | |")
    if "eig_error" in sub:
        lines += ["", f"Largest relative difference of socc's eigenvalues from SLICOT's on these pulses: "
                      f"{sub['eig_error']:.1e}."]
    if "socc_products" in sub:
        per = lambda key: 1e6 / sub[key]
        lines += ["", f"Per pulse, socc's A, C path takes {per('socc_ac'):.0f} us, of which {per('socc_products'):.0f} us "
                      f"are the lagged products of its first Gram block row ({2 * BLOCK_ROWS} lags x 16 channel "
                      "pairs x 1801 samples, about 576,000 multiply-adds, at the limit of this CPU's 256-bit FMA units)"
                  + (f"; SLICOT takes {per('slicot_ac'):.0f} us." if "slicot_ac" in sub else ".")]
    lines += [
        "",
        "Half bandwidth against the simulator's truth (32 cavities x 40 pulses, noise 1e-3 of full",
        "scale; bias = mean error, spread = standard deviation per cavity over pulses, averaged):",
        "",
        "| estimator | cavity-pulses/s | bias (Hz) | spread (Hz) |",
        "| --- | ---: | ---: | ---: |",
        f"| socc `physics` | {phys['physics_rate']:,.0f} | {phys['physics_bias']:+.3f} | {phys['physics_spread']:.3f} |",
        f"| socc `physics`, 2 threads | {phys['physics_rate_2']:,.0f} | | |",
        f"| socc `inverse` (via `identify`) | | {phys['inverse_bias']:+.3f} | {phys['inverse_spread']:.3f} |",
        f"| socc `subspace` (decimated 32 us, 5 block rows, via `identify`) | | {phys['subspace_bias']:+.1f} | {phys['subspace_spread']:.1f} |",
    ]
    if "llrf_decay_rate" in phys:
        lines += [
            f"| llrflibs `half_bw_decay` (decay fit) | {phys['llrf_decay_rate']:,.0f} | {phys['llrf_decay_bias']:+.3f} | {phys['llrf_decay_spread']:.3f} |",
            f"| llrflibs `cav_par_pulse` (intra-pulse) | {phys['llrf_pulse_rate']:,.0f} | | |",
        ]
    lines += [
        "",
        f"Detuning independence: piezo off at 20 MV/m, the detuning swings by {lfd['swing']:.0f} Hz within the pulse, "
        "static tuner offsets +/-100 Hz, probe noise 3e-4 (16 cavities x 10 pulses):",
        "",
        "| method | mean half-bandwidth error (Hz) | largest error (Hz) |",
        "| --- | ---: | ---: |",
    ] + [f"| {m} | {lfd[m][0]:+.2f} | {lfd[m][1]:.2f} |" for m in ("physics", "inverse", "greybox", "subspace")] + [
        "",
        "The constant-coefficient models (greybox, subspace) are biased by the swing, as the paper",
        "observed for its black-box residuals; the energy-balance estimators are not.",
        "",
        "One station pulse (32 cavities) through `identify`, end to end (the compiled kernels share",
        "the cavities among numba's threads; `NUMBA_NUM_THREADS` or `numba.set_num_threads` set how many):",
        "",
        "| method | ms, estimates only, 1 thread | ms, estimates only, 2 threads | ms, with fits, 1 thread |",
        "| --- | ---: | ---: | ---: |",
    ] + [f"| {k} | {v[0]:.2f} | " + " | ".join(f"{x:.2f}" if np.isfinite(x) else "n/a" for x in v[1:]) + " |"
         for k, v in latency.items()]
    write_section("bench_sysid", "\n".join(lines))


if __name__ == "__main__":
    main()
