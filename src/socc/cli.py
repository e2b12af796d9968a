"""The ``socc`` command: parse, convert units, call the library, print, return an exit code.

Exit codes: 0 success, 1 the work ran but found a problem (e.g. alarms when asked to fail
on them), 2 bad arguments or unusable input (one line on stderr), 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

from ._signals import deferred
from .errors import SoccError

EXIT_OK, EXIT_USAGE, EXIT_INTERRUPTED = 0, 2, 130


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line and an exit code, not a usage dump."""

    def error(self, message):
        raise _UsageError(f"{self.prog}: error: {message}")


def _progress(total, description):
    from tqdm import tqdm

    return tqdm(total=total, desc=description, unit="pulse", disable=not sys.stderr.isatty(), leave=False)


def _positive_int(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a number >= 1, got {value}")
    return value


def _cavity_count(text):
    value = _positive_int(text)
    if value > 64:
        raise argparse.ArgumentTypeError(f"a station has at most 64 cavities, got {value}")
    return value


def _positive_number(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return value


def _fraction(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a fraction, got {text!r}") from None
    if not 0 <= value < 0.5:
        raise argparse.ArgumentTypeError(f"expected a fraction in [0, 0.5), got {value}")
    return value


def _sample_rate(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a sample rate in Hz, got {text!r}") from None
    if not 1e5 <= value <= 1e8:
        raise argparse.ArgumentTypeError(f"sample rate must be within 1e5 .. 1e8 Hz, got {value:g}")
    return value


# -- commands -------------------------------------------------------------------------------

def _simulate_chunks(args, progress=None):
    from .cavity import PulseTiming, Station
    from .cavity.scenarios import make_scenario, simulate

    rng = np.random.default_rng(args.seed)
    config, scenario = make_scenario(args.scenario, args.cavities, rng, station_type=args.station,
                                     timing=PulseTiming(sample_rate_hz=args.sample_rate))
    station = Station(config, rng)
    chunks = simulate(scenario, station, args.pulses, chunk=16)
    if getattr(args, "no_beam_current", False):  # a station whose beam current is not recorded
        chunks = ((batch.replace(beam_current=None), truth) for batch, truth in chunks)
    return config, scenario, chunks


def cmd_simulate(args) -> int:
    from ._threads import read_ahead
    from .io import check_output, record

    output = check_output(args.output, overwrite=args.overwrite, what="archive")
    with _progress(args.pulses, "simulate") as bar:
        config, scenario, chunks = _simulate_chunks(args)
        chunks = read_ahead(chunks)  # the next pulses are simulated while these are written
        events = None if args.no_events else (
            lambda: [(index, config.names[c], kind) for index, c, kind in scenario.events])
        n = record(chunks, output, overwrite=args.overwrite, progress=bar.update, events=events,
                   compression=args.compression)
    extra = f", {len(scenario.events)} operator events" if scenario.events and not args.no_events else ""
    print(f"wrote {n} pulses x {config.n_cavities} cavities ({args.scenario}, seed {args.seed}{extra}) to {output}")
    return EXIT_OK


def cmd_info(args) -> int:
    from .io import open_archive

    with open_archive(args.archive) as archive:
        info = archive.info
        print(f"{info.path}: socc pulse archive, format version 1")
        print(f"  pulses      {info.n_pulses}  (pulse_id {info.first_pulse_id} .. {info.last_pulse_id})")
        print(f"  cavities    {info.n_cavities}: {', '.join(info.cavities)}")
        print(f"  samples     {info.n_samples} at {info.sample_rate_hz / 1e6:g} MHz "
              f"({info.n_samples / info.sample_rate_hz * 1e6:.0f} us), {info.dtype}")
        print(f"  RF          {info.f0_hz / 1e9:g} GHz" + (f", station {info.station}" if info.station else ""))
        print(f"  reflected   {'yes' if info.has_reflected else 'no'};  set point {'yes' if info.has_setpoint else 'no'}")
        if info.has_beam:
            current = archive.file["beam_current"]
            peaks = np.concatenate([np.max(current[i:min(i + 256, info.n_pulses)], axis=1)
                                    for i in range(0, info.n_pulses, 256)] or [np.zeros(0)])
            print(f"  beam        current recorded: beam on {int(np.count_nonzero(peaks > 0))} of {info.n_pulses} "
                  f"pulses, up to {float(peaks.max(initial=0.0)):.2f} mA")
        else:
            print("  beam        no beam current recorded (no beam, or not recorded)")
        events = archive.events()
        if events:
            kinds = sorted({kind for _, _, kind in events})
            print(f"  events      {len(events)} operator events ({', '.join(kinds)})")
        if info.state == "writing":
            print(f"  state       NOT CLOSED CLEANLY: its writer was killed (or is still writing); the "
                  f"{info.n_pulses} pulses committed before that are readable")
        elif info.state == "interrupted":
            print(f"  state       interrupted: the run that wrote it stopped early, after {info.n_pulses} pulses")
        elif info.state is not None:
            print(f"  state       {info.state}")
        truth = archive.truth()
        if truth is None:
            print("  truth       none (measured data)")
        else:
            from .cavity import LABELS

            counts = np.bincount(truth.label.ravel().astype(int), minlength=6)
            text = ", ".join(f"{LABELS[k]} {counts[k]}" for k in range(6) if counts[k])
            print(f"  truth       {text} (cavity-pulses)")
            limits = ", ".join(f"{x:.2f}" for x in truth.quench_limit)
            print(f"  limits      {limits} MV/m")
    return EXIT_OK


STATION_TYPES = ("per-cavity", "vector-sum")
DEMO_BUDGET = 85e6  # bytes of waveforms in the per-cavity run's archive (all the demo writes: under 100 MB)
DEMO_VECTOR_SUM_BUDGET = 3e6  # ... in the vector-sum run's
DEMO_VECTOR_SUM_PULSES = 600  # the vector-sum run of the demo (its law settles within some 400 pulses)


_BACKGROUND = []   # the child compiling the feature kernel, if one was started (kept: not reaped early)


def _compile_in_background() -> None:
    """On a first run, the detector's largest kernel compiles in a second process meanwhile
    (``socc._background_compile``): ``detect``, ``evaluate``, ``run`` and ``demo``."""
    from . import _background_compile

    child = _background_compile.start()
    if child is not None:
        _BACKGROUND.append(child)


def cmd_demo(args) -> int:
    from .io import open_archive
    from .io.keep import read_pulse_table
    from .pipelines import run_station
    from .report import pulse_figure, trend_figure
    from .cavity import PulseTiming

    _compile_in_background()
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    archive, table = out / "run.h5", out / "pulses.csv"
    print(f"socc demo: an {args.cavities}-cavity station; the detector learns its reference from 50 pulses, then "
          f"SOCC drives every cavity to its quench limit for {args.pulses} pulses (and the fixed limiter and the "
          "slow walk run on the same station for comparison); then the same cavities on one klystron under "
          "vector-sum control (European XFEL), where SOCC acts on the station's set point")
    per_cavity, vector_sum = {}, {}
    vs_pulses = min(args.pulses, DEMO_VECTOR_SUM_PULSES)
    with _progress(args.pulses * 3 + vs_pulses * 2, "demo") as bar:
        lines = run_station(args.cavities, args.pulses, seed=args.seed, output=archive, report=out, overwrite=True,
                            progress=bar.update, table=table, stats=per_cavity,
                            waveform_budget=None if args.full_waveforms else DEMO_BUDGET)
        vs_lines = run_station(args.cavities, vs_pulses, seed=args.seed, output=out / "vector-sum.h5",
                               report=out / "vector-sum", overwrite=True, progress=bar.update, stats=vector_sum,
                               station_type="vector-sum", baselines=("limiter",),
                               waveform_budget=None if args.full_waveforms else DEMO_VECTOR_SUM_BUDGET)
    timing = PulseTiming()
    pulse_id, names, rows = read_pulse_table(table)
    alarm = rows["alarm"].astype(bool)
    first, cavity = (np.argwhere(alarm)[0] if alarm.any() else (len(pulse_id) - 1, 0))
    with open_archive(archive) as run:
        kept = run.info.n_pulses
        index = int(np.searchsorted(run.file["pulse_id"][()], pulse_id[first]))
        batch = run.batch(index, index + 1)
        limits = run.truth().quench_limit
    detector = per_cavity.get("detector")
    trace = reference = None
    if detector is not None:  # the half bandwidth within the pulse, at the reference's drive gain
        trace = detector.traces(batch)[0][0, int(cavity)]
        level = detector.reference_.median.get("half_bandwidth")
        reference = None if level is None else float(level[int(cavity)])
    pulse_figure(batch, 0, int(cavity), timing, path=out / "pulse.png",
                 title=f"cavity {names[int(cavity)]}, pulse {batch.pulse_id[0]}: first quench detection",
                 half_bandwidth=trace, reference_half_bandwidth=reference)
    trend_figure(pulse_id, rows["field_mv_m"][:, cavity], rows["setpoint_mv_m"][:, cavity], names[int(cavity)],
                 label=rows["label"][:, cavity], q0_min=rows["q0_min"][:, cavity], limit=limits[int(cavity)],
                 path=out / "trend.png")
    print("\n".join(lines))
    print("\n" + "\n".join(vs_lines[2:]))
    print("\n" + "\n".join(_station_types_table(per_cavity, vector_sum)))
    from .report.control import station_voltage_figure

    series = {}
    for kind, stats in (("per-cavity RF", per_cavity), ("vector sum", vector_sum)):
        for policy, voltage in stats.get("voltage_per_pulse", {}).items():
            if policy in ("socc", "limiter"):
                series[f"{kind}: {'SOCC' if policy == 'socc' else 'fixed limiter at 90 %'}"] = (voltage, policy)
    station_voltage_figure(series, out / "station_voltage.png")
    size = archive.stat().st_size
    what = ("every pulse's waveforms" if args.full_waveforms or kept == len(pulse_id) else
            f"the waveforms of {kept} of {len(pulse_id)} pulses: every cavity's first detection, alarms and faults, "
            "evenly spaced context pulses; --full-waveforms keeps all")
    total = sum(p.stat().st_size for p in out.iterdir() if p.is_file())
    print(f"\nwrote {total / 1e6:.0f} MB in {out}/: run.h5 ({size / 1e6:.0f} MB, {what}), pulses.csv (every pulse's "
          "decisions, set points, fields and truth), summary.html, summary.md, fig8_setpoints_*.png, pulse.png, trend.png, "
          "station_voltage.png (both station types side by side), vector-sum.h5 and vector-sum/ (the vector-sum "
          "station's run and report)")
    return EXIT_OK


def _station_types_table(per_cavity, vector_sum):
    """Both station types side by side: the station voltage under SOCC and the fixed limiter."""
    lines = ["Both station types, the same cavities (station voltage over the last pulses, MV):", "",
             "| station | SOCC | fixed limiter (90 %) | SOCC gains |", "| --- | ---: | ---: | ---: |"]
    for name, stats in (("per-cavity RF (90 % of each cavity's limiter value)", per_cavity),
                        ("vector sum, one klystron (90 % of the weakest cavity's)", vector_sum)):
        voltage = stats.get("station_voltage", {})
        socc, limiter = voltage.get("socc", np.nan), voltage.get("limiter", np.nan)
        lines.append(f"| {name} | {socc:.1f} | {limiter:.1f} | {socc / limiter - 1:+.1%} |")
    return lines


DETECT_EPILOG = """exit codes:
  0  the table was written (alarms or not, unless --fail-on-alarm)
  1  --fail-on-alarm was given and at least one alarm was raised
  2  bad arguments, or an archive that breaks the contract (one line says why)
  130 interrupted (Ctrl-C or SIGTERM); the rows written so far are kept in OUTPUT.partial

The table is written as OUTPUT.partial and renamed to OUTPUT when every pulse is done, so a
file named OUTPUT is always complete; OUTPUT may not be the archive (nor a link to it).
"""


def _add_scale_options(parser):
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--workers", type=_positive_int, default=None,
                       help="several archives on a local Dask cluster of N worker processes")
    group.add_argument("--scheduler", default=None, help="several archives on a running Dask scheduler (tcp://host:port)")
    parser.add_argument("--verbose", action="store_true", help="show Dask's own logs")


def _many(args, output_is_folder=False) -> bool:
    """Several archives (or --workers/--scheduler, or -o a folder): the run over many archives."""
    if len(args.archive) > 1 or args.workers is not None or args.scheduler is not None:
        return True
    return args.output is not None and (output_is_folder or Path(args.output).is_dir())


def _many_done(command, result, what) -> int:
    for archive, why in result.failed.items():
        print(f"socc {command}: error: {archive}: {why}", file=sys.stderr)
    print(f"wrote {len(result.done)} {what}" + (f"; {len(result.failed)} archive(s) failed" if result.failed else ""))
    return EXIT_OK if result.ok else EXIT_USAGE


def _scale_call(function, *args, **kwargs):
    from .scale import DaskMissingError

    try:
        return function(*args, **kwargs)
    except DaskMissingError as error:
        raise _UsageError(f"socc: error: {error}") from None
    except ValueError as error:
        raise _UsageError(f"socc: error: {error}") from None


def cmd_detect(args) -> int:
    from .io import archive_info, check_output
    from .pipelines import detect_archive

    from .pipelines import parse_method

    try:
        _, evaluator = parse_method(f"{args.method}:{args.evaluator or ''}")
    except ValueError as error:
        raise _UsageError(f"socc detect: error: {error}") from None
    if args.threshold is not None and evaluator != "threshold":
        raise _UsageError(f"socc detect: error: --threshold applies to the threshold evaluator, not {evaluator!r}")
    _compile_in_background()
    if _many(args):
        from .scale import detect_many

        with _progress(len(args.archive), "detect") as bar:
            bar.unit = "archive"
            result = _scale_call(detect_many, args.archive, args.output, workers=args.workers,
                                 scheduler=args.scheduler, overwrite=args.overwrite, progress=bar.update,
                                 verbose=args.verbose, method=args.method, evaluator=args.evaluator,
                                 reference_pulses=args.reference_pulses, threshold=args.threshold,
                                 follow=not args.no_follow)
        for archive, counts in result.done.items():
            print(f"{archive}: {counts['rows']} rows to {counts['output']}, {counts['alarms']} alarms")
        alarms = sum(counts["alarms"] for counts in result.done.values())
        status = _many_done("detect", result, f"detection tables to {args.output}/")
        return 1 if status == EXIT_OK and args.fail_on_alarm and alarms else status
    (archive,) = args.archive
    args.archive = archive
    output = check_output(args.output, [args.archive], overwrite=args.overwrite, what="detection table")
    info = archive_info(args.archive)
    with _progress(info.n_pulses, "detect") as bar:
        counts = detect_archive(args.archive, output, method=args.method, evaluator=args.evaluator,
                                reference_pulses=args.reference_pulses, threshold=args.threshold,
                                overwrite=args.overwrite, progress=bar.update, follow=not args.no_follow)
    status = ", ".join(f"{k} {v}" for k, v in sorted(counts["status"].items()))
    print(f"wrote {counts['rows']} rows to {output}: {counts['alarms']} alarms ({status})")
    return 1 if args.fail_on_alarm and counts["alarms"] else EXIT_OK


def cmd_evaluate(args) -> int:
    from .io import archive_info, open_archive
    from .pipelines import evaluate_archive
    from .report.evaluation import cause_table, score_table, write_evaluation_report

    specs = [s.strip() for s in args.methods.split(",") if s.strip()]
    from .pipelines import parse_method

    if not specs:
        raise _UsageError("socc evaluate: error: --methods names no METHOD[:EVALUATOR]")
    for spec in specs:
        try:
            parse_method(spec)
        except ValueError as error:
            raise _UsageError(f"socc evaluate: error: --methods: {error}") from None
    _compile_in_background()
    if _many(args, output_is_folder=True):
        from .scale import evaluate_many

        if args.output is None:
            raise _UsageError("socc evaluate: error: with several archives, -o names the folder for the reports")
        if args.report:
            raise _UsageError("socc evaluate: error: --report is for one archive; with several, -o names the folder")
        with _progress(len(args.archive), "evaluate") as bar:
            bar.unit = "archive"
            result = _scale_call(evaluate_many, args.archive, args.output, specs, workers=args.workers,
                                 scheduler=args.scheduler, overwrite=args.overwrite, progress=bar.update,
                                 verbose=args.verbose, reference_pulses=args.reference_pulses,
                                 follow=not args.no_follow, use_events=not args.no_events)
        from .scale import combined_scores
        from types import SimpleNamespace

        print(score_table(SimpleNamespace(scores=combined_scores(result.done, specs))))
        print(f"report: {result.summary}")
        return _many_done("evaluate", result, f"archive reports to {args.output}/")
    (archive,) = args.archive
    args.archive = archive
    info = archive_info(args.archive)
    scored = max(info.n_pulses - args.reference_pulses, 0) * len(specs)
    with _progress(scored, "evaluate") as bar:
        evaluation = evaluate_archive(args.archive, specs, reference_pulses=args.reference_pulses,
                                      progress=bar.update, follow=not args.no_follow,
                                      use_events=not args.no_events)
    print(f"{info.path}: {info.n_pulses} pulses x {info.n_cavities} cavities; the first "
          f"{args.reference_pulses} are the reference")
    print(score_table(evaluation))
    by_cause = cause_table(evaluation)
    if by_cause:
        print(by_cause)
    if args.report:
        with open_archive(args.archive) as archive:
            written = write_evaluation_report(archive, evaluation, args.report)
        print("report: " + ", ".join(str(p) for p in written))
    return EXIT_OK


def cmd_run(args) -> int:
    from .io import check_output
    from .pipelines import run_station

    output = check_output(args.output, overwrite=args.overwrite, what="archive")
    report = Path(args.report) if args.report else output.with_suffix("").with_name(output.stem + "-report")
    if args.station == "vector-sum" and args.mode != "operate":
        raise _UsageError("socc run: error: --mode find-limit searches each cavity's limit: it needs --station per-cavity")
    if args.coupler_loop != "off" and args.station != "vector-sum":
        raise _UsageError("socc run: error: --coupler-loop is for --station vector-sum")
    _compile_in_background()
    n_runs = 1 + (0 if args.mode != "operate" or args.no_baselines else 1 if args.station == "vector-sum" else 2)
    with _progress(args.pulses * n_runs, f"run ({args.mode})") as bar:
        lines = run_station(args.cavities, args.pulses, seed=args.seed, mode=args.mode, output=output, report=report,
                            limiter_error=args.limiter_error, overwrite=args.overwrite, progress=bar.update,
                            baselines=() if args.no_baselines or args.mode != "operate" else ("limiter", "walk"),
                            station_type=args.station, coupler_loop=args.coupler_loop)
    print("\n".join(lines))
    print(f"\nwrote {output} and {report}/")
    return EXIT_OK


def _run_until_stopped(target, stop, ready=None):
    """Run ``target`` in a thread; Ctrl-C or SIGTERM (recorded by the deferred handlers) ask it
    to ``stop``. Returns when it has finished; re-raises what it raised."""
    import threading

    from ._signals import requested

    failure = []

    def work():
        try:
            target()
        except BaseException as error:  # handed to the main thread
            failure.append(error)

    thread = threading.Thread(target=work, name="socc-service", daemon=True)
    thread.start()
    while thread.is_alive():
        thread.join(0.2)
        if requested():
            stop()
            thread.join(30)
            break
    if failure:
        raise failure[0]


def cmd_ioc(args) -> int:
    from .service.ioc import ReplayIOC, SimulatedIOC

    if args.replay:
        if args.truth or args.write_config:
            raise _UsageError("socc ioc: error: --truth and --write-config belong to the simulated station, not --replay")
        ioc = ReplayIOC(args.prefix, args.replay, rate=args.rate, pulses=args.pulses, hard_max=args.hard_max)
        print(f"socc ioc: replaying {args.replay} ({ioc.pulses} pulses, {len(ioc.names)} cavities) as {args.prefix} at "
              f"{args.rate:g} pulses/s; Ctrl-C stops", flush=True)
        _run_until_stopped(ioc.run, ioc.stop)
        print(f"socc ioc: served {ioc.served} pulses")
        return EXIT_OK
    ioc = SimulatedIOC(args.prefix, args.cavities, args.seed, scenario=args.scenario, rate=args.rate,
                       pulses=args.pulses, truth=args.truth, hard_max=args.hard_max,
                       beam_pv=False if args.no_beam_pv else None, station_type=args.station)
    if args.write_config:
        ioc.write_config(args.write_config)
        print(f"wrote the station configuration for socc serve to {args.write_config}")
    lever = f"one vector-sum set point {args.prefix}SP" if args.station == "vector-sum" else \
        f"set points {args.prefix}C1:SP..C{args.cavities}:SP"
    print(f"socc ioc: {args.cavities} cavities as {args.prefix}C1..C{args.cavities} ({lever}) at {args.rate:g} "
          f"pulses/s ({args.scenario}, seed {args.seed}); Ctrl-C stops", flush=True)
    _run_until_stopped(ioc.run, ioc.stop)
    print(f"socc ioc: served {ioc.served} pulses" + (f", truth in {args.truth}" if args.truth else ""))
    return EXIT_OK


def cmd_serve(args) -> int:
    from .service.config import ServiceConfig, load_config
    from .service.serve import StationService

    if args.config:
        config = load_config(args.config, cavities=args.cavities)
    elif args.cavities:
        config = ServiceConfig.default(args.cavities)
    else:
        raise _UsageError("socc serve: error: give --config station.toml or --cavities N")
    service = StationService(args.prefix, config, mode=args.mode, acf=args.acf, archive=args.archive,
                             state_file=args.state, audit=args.audit)
    print(f"socc serve: station {args.prefix} ({len(config.cavities)} cavities), mode {args.mode}; "
          f"publishing {args.prefix}SOCC:* and {args.prefix}<cavity>:SOCC:*; Ctrl-C stops", flush=True)
    _run_until_stopped(service.run, service.stop)
    print(f"socc serve: stopped after {service.heartbeat} heartbeats; missed pulses {service.missed}")
    return EXIT_OK


def _prefix(text):
    if not text or not text.endswith(":") or any(ch.isspace() for ch in text):
        raise argparse.ArgumentTypeError(f"a PV prefix ends in ':' and has no spaces, e.g. SIM:A1:, got {text!r}")
    return text


def _rate(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected pulses per second, got {text!r}") from None
    if not 0 < value <= 100:
        raise argparse.ArgumentTypeError(f"a pulse rate must be within (0, 100] Hz, got {text}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="socc", description=__doc__.splitlines()[0])
    from . import __version__

    parser.add_argument("--version", action="version", version=f"socc {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    from ._names import SCENARIOS

    sim = sub.add_parser("simulate", help="simulate an RF station into a pulse archive")
    sim.add_argument("--cavities", type=_cavity_count, default=8, help="cavities in the station (1-64)")
    sim.add_argument("--pulses", type=_positive_int, default=100, help="number of RF pulses")
    sim.add_argument("--seed", type=int, default=0, help="random seed (results reproducible by seed)")
    sim.add_argument("--scenario", choices=sorted(SCENARIOS), default="nominal")
    sim.add_argument("--station", choices=STATION_TYPES, default="per-cavity",
                     help="per-cavity RF, or one klystron under vector-sum control (European XFEL)")
    sim.add_argument("--sample-rate", type=_sample_rate, default=1e6, help="Hz (1e6 DAQ, 9.03e6 controller)")
    sim.add_argument("--no-beam-current", action="store_true",
                     help="do not record the beam current (a station with beam whose current is not archived)")
    sim.add_argument("--no-events", action="store_true",
                     help="do not record the operator events (coupler moves) in /events")
    sim.add_argument("-o", "--output", required=True, help="archive to write (.h5)")
    sim.add_argument("--overwrite", action="store_true", help="replace an existing file")
    sim.add_argument("--compression", choices=("gzip", "blosc", "zstd"), default=None,
                     help="compress the waveforms: gzip (any HDF5 reader), blosc (LZ4) or zstd (Blosc2), the last "
                          "two with hdf5plugin (docs/benchmarks.md: ratios and speeds)")
    sim.set_defaults(func=cmd_simulate)

    info = sub.add_parser("info", help="describe a pulse archive")
    info.add_argument("archive")
    info.set_defaults(func=cmd_info)

    from ._names import EVALUATORS, METHODS

    detect = sub.add_parser("detect", help="quench detection on every pulse of an archive -> CSV table",
                            epilog=DETECT_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    detect.add_argument("archive", nargs="+", help="one archive, or several (then -o names a folder)")
    detect.add_argument("-o", "--output", required=True,
                        help="detection table to write (.csv); with several archives, a folder for OUT/<stem>.csv")
    detect.add_argument("--method", choices=METHODS, default="physics")
    detect.add_argument("--evaluator", choices=sorted(EVALUATORS), default=None,
                        help="default: the method's own (physics, greybox, loaded-q: threshold; subspace: rule)")
    detect.add_argument("--reference-pulses", type=_positive_int, default=50,
                        help="first pulses used to learn the nominal reference (paper: 50)")
    detect.add_argument("--threshold", type=_positive_number, default=None,
                        help="alarm threshold in robust sigmas, a finite number > 0 (threshold evaluator; default 8)")
    detect.add_argument("--overwrite", action="store_true")
    detect.add_argument("--fail-on-alarm", action="store_true", help="exit 1 when any alarm was raised")
    detect.add_argument("--no-follow", action="store_true",
                        help="judge every pulse against the first reference (default: follow slow drifts, as socc serve)")
    _add_scale_options(detect)
    detect.set_defaults(func=cmd_detect)

    evaluate = sub.add_parser("evaluate", help="score detectors against an archive's /truth, side by side")
    evaluate.add_argument("archive", nargs="+", help="one archive, or several (then -o names a folder)")
    evaluate.add_argument("-o", "--output", default=None,
                          help="with several archives: folder for OUT/<stem>.md and the combined OUT/summary.md")
    evaluate.add_argument("--overwrite", action="store_true", help="replace existing reports in the -o folder")
    evaluate.add_argument("--methods", default="physics:threshold,physics:svm,subspace:rule,subspace:svm,loaded-q:threshold",
                          help="comma-separated METHOD[:EVALUATOR]")
    evaluate.add_argument("--reference-pulses", type=_positive_int, default=50)
    evaluate.add_argument("--no-follow", action="store_true", help="judge every pulse against the first reference")
    evaluate.add_argument("--no-events", action="store_true",
                          help="ignore the archive's operator events (coupler moves): do not re-learn after them")
    evaluate.add_argument("--report", default=None, help="folder for the figures and summary (one archive)")
    _add_scale_options(evaluate)
    evaluate.set_defaults(func=cmd_evaluate)

    run = sub.add_parser("run", help="closed loop: simulated station + detector + SOCC per cavity")
    run.add_argument("--cavities", type=_cavity_count, default=8)
    run.add_argument("--pulses", type=_positive_int, default=2000, help="controlled pulses (after the reference)")
    run.add_argument("--mode", choices=("operate", "find-limit"), default="operate")
    run.add_argument("--seed", type=int, default=0)
    run.add_argument("--limiter-error", type=_fraction, default=0.05,
                     help="limiter values off the true limits by up to this fraction")
    run.add_argument("--station", choices=STATION_TYPES, default="per-cavity",
                     help="per-cavity RF (SOCC per cavity) or a vector-sum station (SOCC on the station set point)")
    run.add_argument("--coupler-loop", choices=("off", "advise", "on"), default="off",
                     help="vector-sum stations: the loaded-Q loop that flattens the margins (default off)")
    run.add_argument("--no-baselines", action="store_true", help="skip the fixed-limiter and slow-walk runs")
    run.add_argument("-o", "--output", required=True, help="archive of the run (.h5)")
    run.add_argument("--report", default=None, help="report folder (default: next to the archive)")
    run.add_argument("--overwrite", action="store_true")
    run.set_defaults(func=cmd_run)

    demo = sub.add_parser("demo", help="the whole story: an 8-cavity station driven to its quench limits by SOCC, with a report")
    demo.add_argument("--output", default="socc-demo", help="folder for the demo's files")
    demo.add_argument("--pulses", type=_positive_int, default=2000)
    demo.add_argument("--cavities", type=_cavity_count, default=8)
    demo.add_argument("--seed", type=int, default=1)
    demo.add_argument("--full-waveforms", action="store_true",
                      help="keep every pulse's waveforms in run.h5 (about 0.35 MB per pulse of 8 cavities; "
                           "by default only the pulses that matter, within 90 MB)")
    demo.set_defaults(func=cmd_demo, sample_rate=1e6)

    ioc = sub.add_parser("ioc", help="serve socc's simulated station over EPICS PV Access (docs/pv-interface.md)")
    ioc.add_argument("--prefix", type=_prefix, required=True, help="station prefix, ending in ':' (e.g. SIM:A1:)")
    ioc.add_argument("--cavities", type=_cavity_count, default=8)
    ioc.add_argument("--seed", type=int, default=0)
    ioc.add_argument("--scenario", choices=sorted(SCENARIOS), default="nominal")
    ioc.add_argument("--station", choices=STATION_TYPES, default="per-cavity",
                     help="per-cavity set points {P}{C}:SP, or one vector-sum set point {P}SP")
    ioc.add_argument("--rate", type=_rate, default=10.0, help="pulses per second (default 10)")
    ioc.add_argument("--pulses", type=_positive_int, default=None, help="stop after this many pulses")
    ioc.add_argument("--truth", default=None, help="write the simulator's truth of every served pulse (HDF5)")
    ioc.add_argument("--write-config", default=None, metavar="FILE",
                     help="write a station configuration (TOML) for socc serve: names, tested limits, hard maxima")
    ioc.add_argument("--replay", default=None, metavar="ARCHIVE",
                     help="serve a recorded pulse archive instead of the simulator (its pulse ids and times)")
    ioc.add_argument("--no-beam-pv", action="store_true",
                     help="with beam (scenario beam, day), do not publish {P}BEAM:CURRENT (a station that does not)")
    ioc.add_argument("--hard-max", type=_positive_number, default=None,
                     help="the station's own set-point ceiling, MV/m (default 1.2 x the highest true limit)")
    ioc.set_defaults(func=cmd_ioc)

    serve = sub.add_parser("serve", help="the quench detector and SOCC on a live station over EPICS PV Access")
    serve.add_argument("--prefix", type=_prefix, required=True, help="station prefix, ending in ':'")
    serve.add_argument("--config", default=None, help="station configuration (TOML, docs/service.md)")
    serve.add_argument("--cavities", type=_cavity_count, default=None, help="without --config: cavities C1..Cn")
    serve.add_argument("--mode", choices=("monitor", "advise", "control"), default="monitor")
    serve.add_argument("--acf", default=None, help="EPICS access-security file for MODE and RELEARN")
    serve.add_argument("--archive", default=None, metavar="DIR", help="record every pulse and decision (rotating archives)")
    serve.add_argument("--state", default=None, metavar="FILE", help="keep the learnt reference across restarts")
    serve.add_argument("--audit", default=None, metavar="FILE", help="audit log (JSON lines; default: stderr log)")
    serve.set_defaults(func=cmd_serve)
    return parser


def _with_notes(text, error):
    """One line: the message and the notes (e.g. where an incomplete output was left)."""
    return "; ".join([text, *getattr(error, "__notes__", ())])


def _show_warning(message, category, filename, lineno, file=None, line=None):
    """socc's own warnings as one line of the command's output; others as Python shows them."""
    from .errors import PhysicsWarning

    if issubclass(category, PhysicsWarning):
        print(f"socc: warning: {message}", file=sys.stderr)
    else:
        sys.stderr.write(warnings.formatwarning(message, category, filename, lineno, line))


def main(argv=None) -> int:
    """Entry point of the ``socc`` command; returns the exit code."""
    warnings.showwarning = _show_warning
    try:
        with deferred():  # Ctrl-C and SIGTERM stop at the next safe point, alike
            args = build_parser().parse_args(argv)
            if args.func is not cmd_info:   # commands that run kernels say when they compile them
                from ._compile_notice import install
                from ._memory import keep_freed_memory

                install()
                keep_freed_memory()  # a pulse's arrays reuse the last pulse's pages (socc/_memory.py)
            return args.func(args)
    except _UsageError as error:
        print(str(error), file=sys.stderr)
        return EXIT_USAGE
    except (SoccError, OSError, ValueError) as error:
        if isinstance(error, BrokenPipeError):
            return EXIT_OK
        print(_with_notes(f"socc: error: {error}", error), file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt as error:
        print(_with_notes("socc: interrupted", error), file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:  # output piped into `head` and closed: not an error
        sys.stderr.close()
        return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
