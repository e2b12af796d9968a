"""The ``socc`` command: parse, convert units, call the library, print, return an exit code.

Exit codes: 0 success, 1 the work ran but found a problem (e.g. alarms when asked to fail
on them), 2 bad arguments or unusable input (one line on stderr), 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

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
    config, scenario = make_scenario(args.scenario, args.cavities, rng,
                                     timing=PulseTiming(sample_rate_hz=args.sample_rate))
    station = Station(config, rng)
    return config, simulate(scenario, station, args.pulses, chunk=16)


def cmd_simulate(args) -> int:
    from .io import record

    output = Path(args.output)
    if output.exists() and not args.overwrite:
        raise _UsageError(f"socc simulate: error: {output} exists; pass --overwrite to replace it")
    with _progress(args.pulses, "simulate") as bar:
        config, chunks = _simulate_chunks(args)
        n = record(chunks, output, overwrite=args.overwrite, progress=bar.update)
    print(f"wrote {n} pulses x {config.n_cavities} cavities ({args.scenario}, seed {args.seed}) to {output}")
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


def cmd_demo(args) -> int:
    from .cavity import LABELS
    from .io import read_archive, record
    from .report import pulse_figure, pulse_trend_figure

    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    archive = out / "demo.h5"
    args.scenario, args.overwrite = "quench-ramp", True
    with _progress(args.pulses, "demo: simulate") as bar:
        config, chunks = _simulate_chunks(args)
        record(chunks, archive, overwrite=True, progress=bar.update)
    batch, truth = read_archive(archive)
    quenched = np.flatnonzero((truth.label == 3).any(axis=0))
    cavity = int(quenched[0]) if quenched.size else 0
    hard = np.flatnonzero(truth.label[:, cavity] == 3)
    pulse = int(hard[0]) if hard.size else 0
    timing = config.timing
    flattop = slice(timing.fill_end, timing.flattop_end)
    pulse_figure(batch, pulse, cavity, timing, path=out / "pulse.png",
                 title=f"cavity {batch.cavities[cavity]}, pulse {batch.pulse_id[pulse]} ({LABELS[truth.label[pulse, cavity]]})")
    pulse_trend_figure(batch, truth, cavity, flattop, path=out / "trend.png")
    counts = np.bincount(truth.label.ravel().astype(int), minlength=6)
    print(f"socc demo: {batch.n_pulses} pulses x {batch.n_cavities} cavities simulated (quench ramp, seed {args.seed})")
    print("  labels: " + ", ".join(f"{LABELS[k]} {counts[k]}" for k in range(6) if counts[k]))
    print(f"  wrote {archive}, {out / 'pulse.png'}, {out / 'trend.png'}")
    return EXIT_OK


DETECT_EPILOG = """exit codes:
  0  the table was written (alarms or not, unless --fail-on-alarm)
  1  --fail-on-alarm was given and at least one alarm was raised
  2  bad arguments, or an archive that breaks the contract (one line says why)
  130 interrupted (Ctrl-C); the rows written so far are kept
"""


def cmd_detect(args) -> int:
    from .pipelines import detect_archive

    output = Path(args.output)
    if output.exists() and not args.overwrite:
        raise _UsageError(f"socc detect: error: {output} exists; pass --overwrite to replace it")
    from .io import archive_info

    info = archive_info(args.archive)
    with _progress(info.n_pulses, "detect") as bar:
        counts = detect_archive(args.archive, output, method=args.method, evaluator=args.evaluator,
                                reference_pulses=args.reference_pulses, threshold=args.threshold,
                                overwrite=args.overwrite, progress=bar.update)
    status = ", ".join(f"{k} {v}" for k, v in sorted(counts["status"].items()))
    print(f"wrote {counts['rows']} rows to {output}: {counts['alarms']} alarms ({status})")
    return 1 if args.fail_on_alarm and counts["alarms"] else EXIT_OK


def cmd_evaluate(args) -> int:
    from .io import archive_info, open_archive
    from .pipelines import evaluate_archive
    from .report.evaluation import score_table, write_evaluation_report

    specs = [s.strip() for s in args.methods.split(",") if s.strip()]
    from .detect import EVALUATORS, METHODS
    from .pipelines import parse_method

    for spec in specs:
        method, evaluator = parse_method(spec)
        if method not in METHODS or evaluator not in EVALUATORS:
            raise _UsageError(f"socc evaluate: error: --methods: {spec!r} is not METHOD[:EVALUATOR] with METHOD in "
                              f"{list(METHODS)} and EVALUATOR in {sorted(EVALUATORS)}")
    info = archive_info(args.archive)
    scored = max(info.n_pulses - args.reference_pulses, 0) * len(specs)
    with _progress(scored, "evaluate") as bar:
        evaluation = evaluate_archive(args.archive, specs, reference_pulses=args.reference_pulses,
                                      progress=bar.update)
    print(f"{info.path}: {info.n_pulses} pulses x {info.n_cavities} cavities; the first "
          f"{args.reference_pulses} are the reference")
    print(score_table(evaluation))
    if args.report:
        with open_archive(args.archive) as archive:
            written = write_evaluation_report(archive, evaluation, args.report)
        print("report: " + ", ".join(str(p) for p in written))
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="socc", description=__doc__.splitlines()[0])
    from . import __version__

    parser.add_argument("--version", action="version", version=f"socc {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    from .cavity.scenarios import SCENARIOS

    sim = sub.add_parser("simulate", help="simulate an RF station into a pulse archive")
    sim.add_argument("--cavities", type=_cavity_count, default=8, help="cavities in the station (1-64)")
    sim.add_argument("--pulses", type=_positive_int, default=100, help="number of RF pulses")
    sim.add_argument("--seed", type=int, default=0, help="random seed (results reproducible by seed)")
    sim.add_argument("--scenario", choices=sorted(SCENARIOS), default="nominal")
    sim.add_argument("--sample-rate", type=_sample_rate, default=1e6, help="Hz (1e6 DAQ, 9.03e6 controller)")
    sim.add_argument("-o", "--output", required=True, help="archive to write (.h5)")
    sim.add_argument("--overwrite", action="store_true", help="replace an existing file")
    sim.set_defaults(func=cmd_simulate)

    info = sub.add_parser("info", help="describe a pulse archive")
    info.add_argument("archive")
    info.set_defaults(func=cmd_info)

    from .detect import EVALUATORS, METHODS

    detect = sub.add_parser("detect", help="quench detection on every pulse of an archive -> CSV table",
                            epilog=DETECT_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    detect.add_argument("archive")
    detect.add_argument("-o", "--output", required=True, help="detection table to write (.csv)")
    detect.add_argument("--method", choices=METHODS, default="physics")
    detect.add_argument("--evaluator", choices=sorted(EVALUATORS), default="threshold")
    detect.add_argument("--reference-pulses", type=_positive_int, default=50,
                        help="first pulses used to learn the nominal reference (paper: 50)")
    detect.add_argument("--threshold", type=float, default=None, help="alarm threshold in sigmas (threshold evaluator)")
    detect.add_argument("--overwrite", action="store_true")
    detect.add_argument("--fail-on-alarm", action="store_true", help="exit 1 when any alarm was raised")
    detect.set_defaults(func=cmd_detect)

    evaluate = sub.add_parser("evaluate", help="score detectors against an archive's /truth, side by side")
    evaluate.add_argument("archive")
    evaluate.add_argument("--methods", default="physics:threshold,physics:svm,subspace:rule,subspace:svm,loaded-q:threshold",
                          help="comma-separated METHOD[:EVALUATOR]")
    evaluate.add_argument("--reference-pulses", type=_positive_int, default=50)
    evaluate.add_argument("--report", default=None, help="folder for the figures and summary")
    evaluate.set_defaults(func=cmd_evaluate)

    demo = sub.add_parser("demo", help="simulate an 8-cavity station through a quench ramp, with figures")
    demo.add_argument("--output", default="socc-demo", help="folder for the demo's files")
    demo.add_argument("--pulses", type=_positive_int, default=400)
    demo.add_argument("--cavities", type=_cavity_count, default=8)
    demo.add_argument("--seed", type=int, default=1)
    demo.set_defaults(func=cmd_demo, sample_rate=1e6)
    return parser


def main(argv=None) -> int:
    """Entry point of the ``socc`` command; returns the exit code."""
    try:
        args = build_parser().parse_args(argv)
        return args.func(args)
    except _UsageError as error:
        print(str(error), file=sys.stderr)
        return EXIT_USAGE
    except (SoccError, OSError, ValueError) as error:
        print(f"socc: error: {error}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("socc: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
