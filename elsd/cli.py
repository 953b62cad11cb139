"""`elsd` command line: tune, experiment, campaign (offline); run, demo, ctl (the daemon)."""
from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from elsd.schema import ConfigError

EXIT_USAGE = 2


def _whole_number(minimum: int):
    """argparse type: a whole number >= minimum."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {value}")
        return value
    return parse


_positive_int = _whole_number(1)
# GWO's pack: the first population must supply its three leaders, alpha, beta and delta
_agents = _whole_number(3)
_seed = _whole_number(0)     # numpy's generators and the gain file's `seed` take seeds >= 0


def _period(text: str) -> float:
    """argparse type: the control period a tune is made for, s."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not 1e-5 <= value <= 0.1:        # NaN fails too
        raise argparse.ArgumentTypeError(f"must be in [1e-05, 0.1] s, got {text}")
    return value


def _number(what: str, low: float, high: float, unit: str):
    """argparse type: a number in [low, high] (unit for the message)."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if not low <= value <= high:        # NaN fails too
            raise argparse.ArgumentTypeError(f"must be in [{low:g}, {high:g}] {unit}, got {text}")
        return value
    return parse


# the dense verification's frequencies and run length (elsd.experiments.dense's ranges)
_hz = _number("a frequency in Hz", 0.001, 50.0, "Hz")
_seconds = _number("a number of seconds", 3.0, 600.0, "s")
# a joint corner box's half-width (elsd.sim.corners.joint_corners)
_spread = _number("a joint spread such as 0.2", 0.01, 0.9, "(a fraction of each field)")


def _text(text: str) -> str:
    """argparse type: a non-empty string."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must not be empty")
    return text


def _path(text: str) -> Path:
    """argparse type: a path, not empty (Path('') is the working directory: `--out ''` would
    write there)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("must not be empty")
    return Path(text)


def _scenario_name(text: str) -> str:
    """argparse type: a scenario name elsd.scenario.get_scenario resolves (a flight file loads)."""
    from elsd.scenario import get_scenario

    try:
        get_scenario(text)
    except KeyError as exc:
        raise argparse.ArgumentTypeError(exc.args[0]) from None
    except ConfigError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _bounds(text: str) -> tuple[bool, dict[str, tuple[float, float]]]:
    """`thesis` (Table 4.4's box) and/or NAME=LOW:HIGH items: (thesis box?, the overrides)."""
    thesis, out = False, {}
    for item in filter(None, text.split(",")):
        if item.strip() == "thesis":
            thesis = True
            continue
        try:
            name, rng = item.split("=")
            lo, hi = (float(v) for v in rng.split(":"))
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected thesis or NAME=LOW:HIGH[,NAME=LOW:HIGH...], got {item!r}") from None
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise argparse.ArgumentTypeError(f"{item!r}: LOW and HIGH must be finite numbers")
        out[name.strip()] = (lo, hi)
    return thesis, out


def _law_option(text: str) -> tuple[str, float]:
    """NAME=VALUE of a law option (ControllerSpec.law_options), checked against the law in cmd_tune."""
    try:
        name, value = text.split("=")
        number = float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}") from None
    if not math.isfinite(number):
        raise argparse.ArgumentTypeError(f"{text!r}: VALUE must be a finite number")
    return name.strip(), number


class _Parser(argparse.ArgumentParser):
    """A usage error is one line, the shape of every other refusal: what is wrong with which
    argument, and where the usage is (`elsd tune: error: argument --agents: must be >= 3, got 1
    (usage: elsd tune --help)`); exit 2."""

    def error(self, message: str):
        self.exit(EXIT_USAGE, f"{self.prog}: error: {' '.join(message.split())} (usage: {self.prog} --help)\n")


class _SubcommandParser(_Parser):
    """A subcommand's parser: options go before or after its positionals (`elsd ctl start
    --socket P rated-step`), and a usage error names this subcommand's usage, not `elsd`'s."""

    _intermixing = False

    def parse_known_args(self, args=None, namespace=None):
        if self._intermixing:       # parse_known_intermixed_args calls back in here
            return super().parse_known_args(args, namespace)
        self._intermixing = True
        try:
            namespace, extras = self.parse_known_intermixed_args(args, namespace)
        finally:
            self._intermixing = False
        if extras:
            self.error(f"unrecognized arguments: {' '.join(extras)}")
        return namespace, extras


def build_ctl_parser() -> argparse.ArgumentParser:
    """`elsd ctl` alone: the operator's command imports nothing heavy (elsd/daemon_cli.py)."""
    from elsd import daemon_cli

    parser = argparse.ArgumentParser(prog="elsd", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                parser_class=_SubcommandParser)
    daemon_cli.add_ctl(sub)
    return parser


# The daemon's commands (elsd.daemon_cli). `elsd run/demo/ctl ...` builds only their parsers:
# the offline commands' option lists import the tuner, experiments and offline simulation
# (elsd.tune.robust), which the daemon's processes never use (and, in the TCG guest of
# tests/vm, cost each daemon start about half a second).
DAEMON_COMMANDS = ("run", "demo", "ctl")


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; with `command` one of DAEMON_COMMANDS, only the daemon's
    subcommands (the same parsers, without importing what the offline ones need)."""
    import elsd

    parser = _Parser(prog="elsd", description=__doc__)
    parser.add_argument("--version", action="version", version=f"%(prog)s {elsd.__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                parser_class=_SubcommandParser)
    if command not in DAEMON_COMMANDS:
        _add_offline_commands(sub)
    from elsd import daemon_cli
    daemon_cli.add_commands(sub)
    return parser


def _add_offline_commands(sub) -> None:
    """tune, experiment, campaign."""
    from elsd.control import COMPENSATIONS, CONTROLLERS, FILTERS, OBSERVERS
    from elsd.gains import RISK_MEASURES
    from elsd.scenario import DEFAULT_TUNING_SCENARIO, FLIGHT_SYNTAX, SCENARIOS
    from elsd.tune.robust import DEFAULT_RISK, DEFAULT_SET, SCENARIO_SETS

    tune = sub.add_parser("tune", help="tune STSMC or PID gains offline and write a gain file")
    tune.add_argument("--controller", choices=tuple(CONTROLLERS), required=True)
    tune.add_argument("--method", choices=("gwo", "zn"), default="gwo")
    tune.add_argument("--scenario", type=_scenario_name, default=None,
                      metavar="NAME", help=f"tuning scenario (default {DEFAULT_TUNING_SCENARIO}; "
                      f"one of {', '.join(sorted(SCENARIOS))}, or {FLIGHT_SYNTAX})")
    tune.add_argument("--set", dest="scenario_set", default=None, metavar="SET",
                      help=f"robust tune over a scenario set x plant corners instead of one scenario "
                      f"(sets: {', '.join(SCENARIO_SETS)}; the shipped gains: --set {DEFAULT_SET})")
    tune.add_argument("--risk", default=None, metavar="MEASURE",
                      help=f"risk measure over the set's runs, with --set: {' or '.join(RISK_MEASURES)} "
                      f"(default {DEFAULT_RISK})")
    tune.add_argument("--compensation", choices=COMPENSATIONS, default="none",
                      help="motion feed-forward of the tuned controller (default none: the thesis' law)")
    tune.add_argument("--observer", choices=OBSERVERS, default="none",
                      help="disturbance observer of the tuned controller (default none)")
    tune.add_argument("--filter", choices=FILTERS, default="svf",
                      help="the torque sensor's filter of the tuned controller: svf (default: the "
                           "measured torque and its SVF derivative), kalman (the default noise "
                           "parameters of docs/model.md §21; edit the file's kalman: block for your "
                           "sensor), none")
    tune.add_argument("--law-option", dest="law_options", type=_law_option, action="append", default=[],
                      metavar="NAME=VALUE",
                      help="a setting of the law's structure the gains are tuned with and the file "
                           "records, repeatable: stsmc boundary_layer_nm_s, pid reference_feedforward "
                           "and feedforward_lead_s (default: none, the law of today)")
    _executor_options(tune)
    tune.add_argument("--agents", type=_agents, default=20, help="GWO pack size, >= 3 (default 20)")
    tune.add_argument("--iterations", type=_positive_int, default=20)
    tune.add_argument("--seed", type=_seed, default=None, help="GWO seed, >= 0 (default: none, a new draw)")
    tune.add_argument("--cost", choices=("iae", "ise", "itae"), default="iae")
    tune.add_argument("--bounds", type=_bounds, default=(False, {}), metavar="thesis|NAME=LOW:HIGH,...",
                      help="search box: `thesis` for the thesis' Table 4.4 (STSMC q <= 10 1/s), and/or "
                           "per-gain overrides, e.g. Y2=0.0001:100 (default: the project's box, Table "
                           "4.4 with the STSMC's q up to 1000 1/s; docs/model.md, Tuning)")
    _drive_option(tune)
    tune.add_argument("--period", type=_period, default=1e-3,
                      help="control period [s], 1e-05 .. 0.1 (default 0.001; the daemon runs a gain file at 0.2 to 2 x it)")
    tune.add_argument("--params", type=_path, default=None,
                      help="plant parameter file (YAML); with --set, the corners of an entry with a "
                           "std sit at 3 sigma of it (docs/model.md §15)")
    tune.add_argument("--out", type=_path, required=True, help="gain file to write (YAML)")
    tune.add_argument("--quiet", action="store_true", help="no progress bar")

    exp = sub.add_parser("experiment", help="run one of the thesis' experiments on the model")
    exp.add_argument("name", choices=("compare", "step", "extra-torque", "random", "bandwidth", "flight"))
    exp.add_argument("--flight", action="append", default=None, metavar="NAME|FILE",
                     help="with `flight`: a shipped flight's name or a flight file (CSV or els-flight/1 "
                          "YAML); repeatable; default every shipped flight")
    exp.add_argument("--set", dest="scenario_set", choices=("rated", "thesis"), default="rated",
                     help="scenario set: within ratings (default) or the thesis' idealized one")
    exp.add_argument("--gains-dir", type=_path, default=None,
                     help="folder with stsmc_gwo.yaml, pid_gwo.yaml, pid_zn.yaml "
                          "(default: the shipped files for --set rated; tuned now for --set thesis, "
                          "except extra-torque's closed loop, which runs the shipped files)")
    exp.add_argument("--seed", type=_seed, default=1, help="GWO seed (>= 0) when tuning for --set thesis")
    _drive_option(exp)
    exp.add_argument("--params", type=_path, default=None)
    exp.add_argument("--out", type=_path, required=True)
    # issue 19, item 2: the dense verification (elsd/experiments/dense.py)
    exp.add_argument("--dense", action="store_true",
                     help="with `bandwidth`: the dense verification instead of the default grid: 20 s runs "
                          "0.05 Hz apart from 0.5 to 15 Hz, every 1 s window after the settle judged "
                          "(docs/results.md section 13)")
    exp.add_argument("--from", dest="dense_from", type=_hz, default=None, metavar="HZ",
                     help="with --dense: the first frequency (default 0.5)")
    exp.add_argument("--to", dest="dense_to", type=_hz, default=None, metavar="HZ",
                     help="with --dense: the last frequency (default 15)")
    exp.add_argument("--step", dest="dense_step", type=_hz, default=None, metavar="HZ",
                     help="with --dense: the grid's spacing (default 0.05)")
    exp.add_argument("--duration", dest="dense_duration", type=_seconds, default=None, metavar="S",
                     help="with --dense: each run's length, fade-in included, 3 .. 600 (default 20; the "
                          "verification's figures are from 20 s runs, a shorter one is a quick look)")
    exp.add_argument("--corners", action="store_true",
                     help="with --dense: also every single corner of the default experiment (default: "
                          "the nominal plant only)")
    exp.add_argument("--joint", type=_spread, default=None, metavar="S",
                     help="with `bandwidth --dense` or `extra-torque`: also every joint corner at +-S "
                          "(J_d, K_s, the drive's gain and J_a together, 2^4 plants; e.g. 0.2)")

    camp = sub.add_parser("campaign", help="closed-loop runs over uncertain plants, delays, scenarios "
                                           "and gain sets (docs/campaigns.md)")
    camp.add_argument("spec", type=_path, help="campaign spec (YAML, schema els-campaign/1)")
    camp.add_argument("--out", type=_path, required=True, help="output folder (created; must be empty)")
    _executor_options(camp)
    camp.add_argument("--resume", action="store_true",
                      help="continue an interrupted campaign in --out from the batches it wrote")
    camp.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_identify(sub)

    # issue 18, item 4: the bench's own loading bandwidth from a recorded dwell run
    report = sub.add_parser("report", help="loading bandwidth of a recorded sine-dwell run (dwell-*): "
                                           "per-frequency amplitude error, phase lag, dual-ten, tracking")
    report.add_argument("run_dir", type=_path, metavar="RUN_DIR",
                        help="the run's folder (summary.json, can.log: elsd run --out)")
    report.add_argument("--out", type=_path, default=None,
                        help="folder for report.md, report.json, frequency_response.png (default RUN_DIR)")
    report.set_defaults(handler=cmd_report)


def _executor_options(parser) -> None:
    parser.add_argument("--executor", choices=("local", "dask"), default=None,
                        help="where the runs go: local (default: this machine's cores) or dask "
                             "(pip install \"elsd[dask]\"); --scheduler or --dask-local imply dask")
    parser.add_argument("--scheduler", type=_text, default=None, metavar="tcp://HOST:8786",
                        help="a running Dask scheduler")
    parser.add_argument("--dask-local", type=_positive_int, default=None, metavar="N",
                        help="start a Dask LocalCluster of N worker processes on 127.0.0.1")


def _executor(args):
    from elsd.campaign.executors import make_executor
    from elsd.campaign.runs import warm

    name = args.executor or ("dask" if args.scheduler or args.dask_local else "local")
    return make_executor(name, args.scheduler, args.dask_local, warm)


def _tune_executor(args):
    """None: the tune runs in this process (--executor local, the default); a Dask executor
    for a robust tune that asks for one."""
    if args.executor is None and args.scheduler is None and args.dask_local is None:
        return None
    executor = _executor(args)
    if executor.name == "local":
        executor.close()
        return None
    return executor


def _resume_command(args) -> str:
    """The command that continues this campaign: the same spec, folder and executor flags."""
    import shlex

    words = ["elsd", "campaign", str(args.spec), "--out", str(args.out), "--resume"]
    for flag, value in (("--executor", args.executor), ("--scheduler", args.scheduler),
                        ("--dask-local", args.dask_local)):
        if value is not None:
            words += [flag, str(value)]
    return shlex.join(words)


def cmd_campaign(args) -> int:
    import signal
    import threading

    from elsd.campaign import Interrupted, batches, parts_written, prepare, run_campaign
    from elsd.campaign.executors import ClusterFault
    from elsd.campaign.spec import load_spec

    def say(line: str) -> None:
        print(f"elsd campaign: {line}", file=sys.stderr)

    spec = load_spec(args.spec)
    # a wrong --out, an unreachable or silent scheduler, workers of other versions: refused
    # before anything is written in --out
    plan = prepare(spec, args.out, args.resume)
    for line in spec.warnings:
        say(f"warning: {line}")
    executor = _executor(args)
    bar = None
    if not args.quiet and sys.stderr.isatty():
        from tqdm import tqdm
        bar = tqdm(total=spec.n_runs, desc="campaign", unit="run", file=sys.stderr)
    # SIGINT stops between two batches (a signal inside a numba kernel would abort the batch
    # with an unhelpful error); a second one interrupts at once
    stop = threading.Event()

    def on_sigint(signum, frame):
        stop.set()
        signal.signal(signal.SIGINT, signal.default_int_handler)
    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        summary = run_campaign(spec, args.out, executor, progress=bar.update if bar else None, plan=plan,
                               stop=stop.is_set, say=say)
    except (Interrupted, KeyboardInterrupt) as exc:
        say(f"interrupted ({exc or 'at once'}); continue with: {_resume_command(args)}")
        return 130
    except ClusterFault as exc:
        say(f"{exc}; {parts_written(args.out)} of {len(batches(spec))} batches kept in {args.out}/parts; "
            f"continue with: {_resume_command(args)}")
        return 1
    finally:
        signal.signal(signal.SIGINT, previous)
        if bar is not None:
            bar.close()
        try:
            executor.close()
        except Exception:       # a lost cluster's client may fail to close; the line above said why
            pass
    print((args.out / "summary.md").read_text())
    print(f"wrote {args.out}/runs.parquet, runs.csv, summary.md, summary.json and 3 PNG plots "
          f"({summary['runs']} runs on {summary['executor']})")
    return 0


def _drive_option(parser) -> None:
    from plant_emulator.params import DRIVE_COMMANDS

    parser.add_argument("--drive", choices=tuple(DRIVE_COMMANDS), default="dbc",
                        help="the loading drive: dbc (the project's DBC drive, commanded an armature "
                             "voltage; default) or cia402 (a CiA 402 drive in cyclic synchronous "
                             "torque mode, commanded a motor torque through its current loop)")


def cmd_tune(args) -> int:
    from elsd.campaign.executors import ClusterFault
    from elsd.control import CONTROLLERS, ControlOptions
    from elsd.gains import RISK_MEASURES
    from elsd.sim.engine import SimSetup
    from elsd.scenario import DEFAULT_TUNING_SCENARIO, get_scenario
    from elsd.output_paths import check_output_file
    from elsd.tune.robust import DEFAULT_RISK, SCENARIO_SETS, corners_at
    from elsd.tune.tuner import (compare_with_shipped, output_paths, tune_gwo, tune_robust, tune_zn,
                                  tuning_bounds, write_outputs)
    from plant_emulator.params import DRIVE_COMMANDS, load_params, load_uncertainty

    command = DRIVE_COMMANDS[args.drive]
    if args.method == "zn" and args.controller != "pid":
        raise ConfigError("--method zn tunes a PID only (use --controller pid)")
    robust = args.scenario_set is not None
    if robust and args.scenario_set not in SCENARIO_SETS:
        raise ConfigError(f"--set {args.scenario_set}: unknown scenario set (sets: {', '.join(SCENARIO_SETS)})")
    if robust and (args.scenario is not None or args.method != "gwo"):
        raise ConfigError("--set tunes with GWO over the set's own scenarios: drop "
                          + ("--scenario" if args.scenario is not None else "--method zn"))
    if args.risk is not None and not robust:
        raise ConfigError("--risk applies to a robust tune only (add --set NAME)")
    if not robust and (args.executor, args.scheduler, args.dask_local) != (None, None, None):
        raise ConfigError("--executor, --scheduler and --dask-local apply to a robust tune only (add --set NAME)")
    if args.risk is not None and args.risk not in RISK_MEASURES:
        raise ConfigError(f"--risk {args.risk}: unknown risk measure (one of {', '.join(RISK_MEASURES)})")
    scenario = get_scenario(args.scenario or DEFAULT_TUNING_SCENARIO)
    if not robust and not scenario.loading_enabled:
        raise ConfigError(f"--scenario {scenario.name}: open loop (U_d = 0, no controller in the "
                          f"loop): nothing to tune on it; choose a closed-loop scenario, e.g. "
                          f"{scenario.name.replace('-extra-', '-sine-')}")
    for path in output_paths(args.out, convergence=args.method == "gwo"):
        check_output_file(path, "--out")
    if args.method == "zn" and (args.compensation, args.observer, args.filter) != ("none", "none", "svf"):
        raise ConfigError("--method zn tunes the thesis' PID: drop --compensation, --observer and --filter")
    params = load_params(args.params)
    # a robust tune's corners sit at the file's uncertainty where it gives one (elsd/sim/corners.py)
    uncertainty = load_uncertainty(args.params) if robust else {}
    if robust:
        print(f"corners: {corners_at(params, uncertainty, args.params, command, SCENARIO_SETS[args.scenario_set])}")
    if args.method == "zn" and args.law_options:
        raise ConfigError("--method zn tunes the thesis' PID: drop --law-option")
    spec = CONTROLLERS[args.controller]
    law_options = {}
    for name, value in args.law_options:
        option = spec.law_option(name)
        if option is None:
            raise ConfigError(f"--law-option {name}: not an option of the {args.controller} law "
                              f"(its options: {', '.join(o.name for o in spec.law_options) or 'none'})")
        low, high = option.admissible
        if not low <= value <= high:
            raise ConfigError(f"--law-option {name}={value:g}: must be in [{low:g}, {high:g}] {option.unit}")
        if value != option.default:
            law_options[name] = value
        else:
            law_options.pop(name, None)
    options = ControlOptions(args.compensation, args.observer, filter=args.filter,
                             law_options=tuple(sorted(law_options.items())))
    setup = SimSetup(scenario, params, args.period,
                     options=options, command=command)
    if args.method == "zn":
        result = tune_zn(setup, args.cost)
        kp_unit = CONTROLLERS["pid"].gains_for(command)[0].unit
        print(f"ultimate gain K_u = {result.cycle.K_u:.6g} {kp_unit}, period P_u = {result.cycle.P_u:.6g} s "
              f"(thesis, voltage drive: 58.5 V/(N*m), 1.93 s)")
    else:
        thesis, overrides = args.bounds
        bounds = {s.name: s.thesis for s in CONTROLLERS[args.controller].gains_for(command)} if thesis else {}
        bounds |= overrides
        try:
            tuning_bounds(args.controller, bounds, command)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        executor = _tune_executor(args) if robust else None
        progress = None if args.quiet else _progress_bar(args.iterations)
        try:
            if robust:
                try:
                    result = tune_robust(params, args.controller, args.scenario_set, args.risk or DEFAULT_RISK,
                                         args.cost, args.agents, args.iterations, args.seed, bounds,
                                         progress, args.period, options, executor, command, uncertainty)
                except ValueError as exc:       # nothing feasible found: say so, write nothing
                    raise ConfigError(f"{exc}; widen --bounds or give more --agents/--iterations") from None
                except ClusterFault as exc:     # the cluster, not the tune: one line, nothing written
                    print(f"elsd tune: {exc}: the tune stopped, no gain file written; run it again"
                          f" when the cluster is back (or without --scheduler/--dask-local)",
                          file=sys.stderr)
                    return 1
                finally:
                    if executor is not None:
                        executor.close()
            else:
                result = tune_gwo(setup, args.controller, args.cost, args.agents, args.iterations,
                                  args.seed, bounds, progress)
        finally:
            if progress is not None:
                progress.close()
    gf = result.gain_file
    gains = ", ".join(f"{k} = {v:.6g}" for k, v in gf.gains.items())
    print(f"{gf.controller} ({gf.method}) on {gf.scenario}: {gains}; {gf.cost_metric} = {gf.cost_value:.6g}")
    for path in write_outputs(result, args.out):
        print(f"wrote {path}")
    print(compare_with_shipped(result, setup, uncertainty))
    return 0


def _progress_bar(iterations: int):
    """tqdm on a terminal; in a file or pipe (a log), no carriage-return redraws: one plain line
    per tenth of the run."""
    if not sys.stderr.isatty():
        every = max(1, iterations // 10)

        def line(iteration: int, best: float) -> None:      # iteration counts from 0
            done = iteration + 1
            if done % every == 0 or done == iterations:
                print(f"GWO iteration {done}/{iterations}: best {best:.5g}", file=sys.stderr, flush=True)
        line.close = lambda: None  # type: ignore[attr-defined]
        return line

    from tqdm import tqdm

    bar = tqdm(total=iterations, desc="GWO", unit="it", file=sys.stderr)

    def update(iteration: int, best: float) -> None:
        bar.set_postfix_str(f"best {best:.5g}")
        bar.update(1)
    update.close = bar.close  # type: ignore[attr-defined]
    return update


def cmd_experiment(args) -> int:
    from elsd.experiments import EXPERIMENTS, check_set, compensation_both_ways
    from elsd.output_paths import check_output_dir
    from plant_emulator.params import DRIVE_COMMANDS, load_params

    command = DRIVE_COMMANDS[args.drive]
    check_set(args.name, args.scenario_set)
    params = load_params(args.params)
    check_output_dir(args.out, "--out")
    if args.flight is not None and args.name != "flight":
        raise ConfigError("--flight applies to `elsd experiment flight` only")
    if args.joint is not None and not (args.dense or args.name == "extra-torque"):
        raise ConfigError("--joint applies to `elsd experiment bandwidth --dense` and `extra-torque` only")
    dense = _dense_options(args)
    fn = EXPERIMENTS[args.name]
    if dense is not None:
        from elsd.experiments.dense import dense_bandwidth

        controllers = _load_gain_files(args.gains_dir, command)
        args.out.mkdir(parents=True, exist_ok=True)
        plants = _plants(params, command, args.corners, args.joint)
        result = dense_bandwidth(params, controllers, args.out, frequencies=dense["frequencies"],
                                 duration_s=dense["duration_s"], plants=plants, command=command)
        print((args.out / "results.md").read_text())
        for label, entry in result["controllers"].items():
            for plant, data in entry["plants"].items():
                print(f"{label} {plant}: dense-rule bandwidth {data['bandwidth_hz']:g} Hz, "
                      f"{len(data['failing_frequencies_hz'])} of {len(data['points'])} frequencies fail")
        print(f"wrote {args.out}/results.json, results.md, dense_points.csv, dense_windows.csv, dense_bode.png "
              f"({result['wall_time_s']:.1f} s)")
        return 0
    if args.name == "flight":
        from elsd.flight.profile import load_flight, resolve_flight

        for name in args.flight or ():
            load_flight(resolve_flight(name))       # every file loads, or no folder is made
        controllers = _load_gain_files(args.gains_dir, command)
        args.out.mkdir(parents=True, exist_ok=True)
        fn(params, controllers, args.out, command=command, flights=args.flight)
    elif args.name == "extra-torque":
        # the closed loop runs the --gains-dir files (default: the shipped ones), compensation off and on
        controllers = (None if args.gains_dir is None else
                       compensation_both_ways(_load_gain_files(args.gains_dir, command)))
        args.out.mkdir(parents=True, exist_ok=True)
        plants = None if args.joint is None else _plants(params, command, True, args.joint)
        fn(params, args.scenario_set, args.out, controllers=controllers, plants=plants, command=command)
    elif args.gains_dir is None and args.scenario_set == "thesis":
        args.out.mkdir(parents=True, exist_ok=True)
        fn(params, _tune_for_thesis_set(params, args.seed, args.out, command), args.scenario_set, args.out,
           command=command)
    else:
        controllers = _load_gain_files(args.gains_dir, command)      # all of them load, or no folder is made
        args.out.mkdir(parents=True, exist_ok=True)
        fn(params, controllers, args.scenario_set, args.out, command=command)
    print((args.out / "results.md").read_text())
    print(f"wrote {args.out}/results.json, results.md, CSV and PNG files")
    return 0


def _plants(params, command: str, single: bool, joint: float | None) -> dict | None:
    """The plants of an experiment: the nominal one, the single corners when `single`, the joint
    corners at +-joint when given (None: the experiment's default)."""
    from elsd.sim.corners import corners, joint_corners

    if not single and joint is None:
        return None
    plants = corners(params, command=command) if single else {"nominal": params}
    if joint is not None:
        plants.update({f"joint {name}": p for name, p in joint_corners(params, joint, command).items()})
    return plants


def _dense_options(args) -> dict | None:
    """The dense verification's grid and run length from --dense, --from, --to, --step,
    --duration, --corners (None without --dense); ConfigError for a misuse, before any work."""
    from elsd.experiments.dense import (
        DENSE_DURATION_S, DENSE_FROM_HZ, DENSE_STEP_HZ, DENSE_TO_HZ, MAX_POINTS, dense_grid,
    )

    given = [name for name, value in (("--from", args.dense_from), ("--to", args.dense_to),
                                      ("--step", args.dense_step), ("--duration", args.dense_duration),
                                      ("--corners", args.corners or None)) if value is not None]
    if args.dense and args.name != "bandwidth":
        raise ConfigError("--dense applies to `elsd experiment bandwidth` only")
    if not args.dense:
        if given:
            raise ConfigError(f"{given[0]} applies to `elsd experiment bandwidth --dense` only")
        return None
    f_from = DENSE_FROM_HZ if args.dense_from is None else args.dense_from
    f_to = DENSE_TO_HZ if args.dense_to is None else args.dense_to
    step = DENSE_STEP_HZ if args.dense_step is None else args.dense_step
    if f_to < f_from:
        raise ConfigError(f"--to {f_to:g} Hz is below --from {f_from:g} Hz")
    frequencies = dense_grid(f_from, f_to, step)
    if len(frequencies) > MAX_POINTS:
        raise ConfigError(f"--from {f_from:g} --to {f_to:g} --step {step:g} makes {len(frequencies)} "
                          f"frequencies, more than {MAX_POINTS}")
    return {"frequencies": frequencies,
            "duration_s": DENSE_DURATION_S if args.dense_duration is None else args.dense_duration}


def _load_gain_files(gains_dir: Path | None, command: str | None = None) -> dict:
    """{name: (controller, gains, options)} of stsmc_gwo, pid_gwo, pid_zn from `gains_dir` or the
    shipped ones for the drive taking `command` (None: the armature-voltage drive); a file tuned
    for another drive is refused."""
    from elsd.gains import DEFAULT_GAIN_FILES, default_gain_path, load_gain_file
    from plant_emulator.params import ARMATURE_VOLTAGE

    command = command or ARMATURE_VOLTAGE

    controllers = {}
    for name in DEFAULT_GAIN_FILES:
        path = gains_dir / f"{name}.yaml" if gains_dir else default_gain_path(name, command=command)
        gf = load_gain_file(path, expect_controller=name.split("_")[0], expect_command=command)
        controllers[name] = (gf.controller, gf.gains, gf.options)
    return controllers


def _tune_for_thesis_set(params, seed, out: Path, command: str):
    """The thesis tuned on its own 1 Hz scenario: do the same (GWO 20x20 and ZN) for the drive
    taking `command`, record the files."""
    from elsd.sim.engine import SimSetup
    from elsd.scenario import get_scenario
    from elsd.tune.tuner import tune_gwo, tune_zn, write_outputs

    setup = SimSetup(get_scenario("thesis-sine-1hz"), params, command=command)
    results = {"stsmc_gwo": tune_gwo(setup, "stsmc", seed=seed),
               "pid_gwo": tune_gwo(setup, "pid", seed=seed), "pid_zn": tune_zn(setup)}
    gains_dir = out / "gains"
    gains_dir.mkdir(exist_ok=True)
    for name, result in results.items():
        write_outputs(result, gains_dir / f"{name}.yaml")
    return {name: (r.gain_file.controller, r.gain_file.gains) for name, r in results.items()}


def cmd_report(args) -> int:
    from elsd.commission.report import ReportError, report_run
    from elsd.output_paths import check_output_dir

    if args.out is not None:
        check_output_dir(args.out, "--out")
    try:
        result, folder = report_run(args.run_dir, args.out)
    except ReportError as exc:
        print(f"elsd report: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if result.get("kind") == "tracking":
        whole, worst = result["whole_run"], result["worst_window"]
        print(f"{result['profile']}: IAE {whole['iae_nm_s']:.4g} N.m.s, RMS error {whole['rms_error_nm']:.4g} "
              f"N.m, max |e| {whole['max_abs_error_nm']:.4g} N.m"
              + (f"; worst {result['window_s']:g} s window at {worst['start_s']:.3f} s: RMS "
                 f"{worst['rms_error_nm']:.4g} N.m" if worst else ""))
        print(f"wrote {folder}/report.md, report.json, tracking.png")
        return 0
    for p in result["points"]:
        print(f"{p['f_hz']:6g} Hz  amplitude error {p['amplitude_error_pct']:+7.2f} %  phase lag "
              f"{p['phase_lag_deg']:+7.2f} deg  dual-ten {'yes' if p['dual_ten'] else 'no'}")
    for u in result["unmeasured"]:
        print(f"{u['f_hz']:6g} Hz  not measured: {u['reason']}")
    print(f"dual-ten bandwidth {result['bandwidth_hz']:g} Hz; wrote {folder}/report.md, report.json, "
          f"frequency_response.png")
    return 0


# --- elsd identify (elsd/commission/identify.py, docs/model.md "Identification") -----------
def _add_identify(sub) -> None:
    ident = sub.add_parser("identify", help="fit the plant's parameters to a bench's identification "
                                            "runs and write an els-params file (docs/operations.md)")
    ident.add_argument("runs", type=_path, nargs="+", metavar="RUN_DIR",
                       help="run folders of elsd run (summary.json, can.log): ident-chirp, "
                            "ident-multisine, ... of one drive")
    ident.add_argument("--out", type=_path, required=True,
                       help="the identified els-params/1 file (the plot beside it: OUT.png)")
    ident.add_argument("--holdout", type=_path, default=None, metavar="RUN_DIR",
                       help="a run not fitted: the identified model's torque NRMSE on it")
    ident.add_argument("--params", type=_path, default=None, metavar="START.yaml",
                       help="the start values and every parameter not identified (default: the "
                            "built-in plant_emulator/data/els_params.yaml)")
    ident.set_defaults(handler=cmd_identify)


def cmd_identify(args) -> int:
    import yaml

    from elsd.commission.identify import identify, params_document, plot
    from elsd.commission.records import RecordError, load_run
    from plant_emulator.params import DEFAULT_PATH, load_params

    start = load_params(args.params)
    try:
        runs = [load_run(path) for path in args.runs]
        holdout = load_run(args.holdout) if args.holdout is not None else None
        result = identify(runs, start, holdout)
    except RecordError as exc:
        raise ConfigError(str(exc)) from None
    start_doc = yaml.safe_load((Path(args.params) if args.params else DEFAULT_PATH).read_text())
    doc = params_document(result, start_doc, [str(p) for p in args.runs])
    args.out.parent.mkdir(parents=True, exist_ok=True)
    header = ("# identified by elsd identify from " + ", ".join(str(p) for p in args.runs)
              + (f", held out {args.holdout}" if args.holdout else "") + "\n"
              + "".join(f"# {line}\n" for line in result.report_lines()))
    args.out.write_text(header + yaml.safe_dump(doc, sort_keys=False, width=200))
    figure = args.out.with_suffix(".png")
    plot(result, figure)
    load_params(args.out)       # what it wrote is a parameter file every command takes
    print("\n".join(result.report_lines()))
    print(f"wrote {args.out} and {figure}")
    return 0


def main(argv: list[str] | None = None) -> int:
    words = sys.argv[1:] if argv is None else argv
    parser = build_ctl_parser() if words[:1] == ["ctl"] else build_parser(words[0] if words else None)
    args = parser.parse_args(argv)
    handlers = {"tune": cmd_tune, "experiment": cmd_experiment, "campaign": cmd_campaign}
    try:
        if args.command in handlers:
            return handlers[args.command](args)
        return args.handler(args)
    except ConfigError as exc:
        print(f"elsd {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE


if __name__ == "__main__":
    sys.exit(main())
