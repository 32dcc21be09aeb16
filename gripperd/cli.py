"""`gripperd`: the daemon's command line (design, simulate, ...).

Exit status 0 on success; otherwise non-zero with a one-line error on stderr.  ``--json`` prints
one JSON object on stdout.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn

from gripperd import __version__
from gripperd.config import DEFAULT_CONFIG, ENV_CONFIG, Config, ConfigError, load_config

if TYPE_CHECKING:
    from gripperd.design import Design


class UsageError(Exception):
    """A bad command-line value; reported in one line."""


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (raised, so ``main`` prints one line and returns 2)."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{message} (see '{self.prog} --help')")


def _json_safe(value: Any) -> Any:
    """Strict JSON: a non-finite float becomes null (JSON has no NaN or Infinity); numpy
    scalars and arrays become numbers and lists."""
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):
        value = value.tolist()
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def _emit(obj: dict, as_json: bool, text: str) -> None:
    if as_json:
        json.dump(_json_safe(obj), sys.stdout, allow_nan=False)
        sys.stdout.write("\n")
    else:
        print(text)


def cmd_design(args: argparse.Namespace) -> int:
    from gripperd.design import design
    from gripperd.report import design_report, format_design

    cfg = load_config(args.config)
    if args.measure_delay:  # the bench DAQ's transport delay, HV disarmed, into the design
        from gripperd.drivers.bench import measure_transport_delay
        from gripperd.drivers.hal import DriverError

        try:
            delay, _ = measure_transport_delay(cfg)
        except DriverError as exc:
            raise UsageError(f"delay measurement: {exc}") from None
        if delay > 8:
            raise UsageError(f"measured transport delay {delay} samples: above the 8 the design "
                             "supports; use a faster DAQ link or smaller blocks")
        cfg = cfg.model_copy(update={"design": cfg.design.model_copy(
            update={"transport_delay_samples": delay})})
    if args.model is not None:  # an identification's [published_model] proposal
        from gripperd.retune import ModelError, adopt_model

        try:
            cfg, d = adopt_model(cfg, args.model.read_text())
        except OSError as exc:
            raise UsageError(f"cannot read {str(args.model)!r}: {exc}") from None
        except ModelError as exc:
            raise UsageError(f"{args.model}: {exc}") from None
    else:
        d = design(cfg)
    if args.show_tick:
        print(tick_source(cfg, d), end="")
        return 0
    report = design_report(cfg, d)
    _emit(report, args.json, format_design(report))
    return 0


def tick_source(cfg: Config, d: Design) -> str:
    """The generated tick code for this design: the compensator's update/predict (every state
    but GRIP) and the fused GRIP step (at the design's operating point)."""
    from gripperd.actuation import InputMap
    from gripperd.compensator import LqgCompensator
    from gripperd.gripstep import build_grip_step
    from gripperd.safety import SafetyChain

    comp = LqgCompensator(d)
    _, _, grip = build_grip_step(comp, InputMap(cfg), SafetyChain.from_config(cfg))
    return ("# LqgCompensator.update / predict (gripperd/compensator.py)\n" + comp.source
            + "\n# the fused GRIP step (gripperd/gripstep.py)\n" + grip)


def cmd_simulate(args: argparse.Namespace) -> int:
    from gripperd.experiments import BY_NAME

    exp = BY_NAME[args.scenario]
    if args.plot is not None and not exp.plot:
        raise UsageError(f"simulate {exp.name} draws no figure: --plot is not available")
    options = {}
    if args.n is not None:
        if "n" not in exp.options:
            raise UsageError(f"simulate {exp.name} takes no --n")
        options["n"] = args.n
    if args.oracle:
        if "oracle" not in exp.options:
            raise UsageError(f"simulate {exp.name} takes no --oracle")
        options["oracle"] = True
    cfg = load_config(args.config)
    result = exp.load()(cfg, args.seed, args.plot, **options)
    _emit(result.summary, args.json, result.text)
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    # BLAS worker threads would spin beside the loop thread: the daemon needs none
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    from gripperd import log
    from gripperd.daemon import Daemon

    log.configure(args.log_level)
    cfg = load_config(args.config)
    if args.clock is not None:
        cfg = cfg.model_copy(update={"loop": cfg.loop.model_copy(update={"clock": args.clock})})
    from gripperd.drivers.bench import build_rig
    from gripperd.drivers.hal import DriverError

    try:
        built = build_rig(cfg)
    except DriverError as exc:
        raise UsageError(f"{'bench' if cfg.hardware is not None else 'simulated'} rig: {exc}"
                         ) from None
    return Daemon(cfg, rig=built.rig, clock=built.host_clock).serve(max_seconds=args.seconds)


def cmd_latency_test(args: argparse.Namespace) -> int:
    from gripperd import rt
    from gripperd.latency import format_latency, run_latency_test

    cfg = load_config(args.config)
    h = rt.harden(cfg.rt.enabled, cfg.rt.priority, cfg.rt.cpu, cfg.rt.lock_memory,
                  cfg.rt.dma_latency)
    rt.freeze_gc(h)
    try:
        result = run_latency_test(args.seconds, cfg.loop.rate_Hz, cfg.loop.spin_margin_s,
                                  prepare=lambda: dict(h.results))
    finally:
        h.close()
    _emit(result, args.json, format_latency(result))
    return 1 if result["failures"] else 0  # the bench's acceptance (docs/bench-setup.md)


def cmd_keygen(args: argparse.Namespace) -> int:
    from gripperd.security import keygen

    public, secret = keygen(args.dir, args.name)
    print(f"public key  {public}  (give to the other side)")
    print(f"secret key  {secret}  (mode 0600, keep here)")
    return 0


def cmd_config_check(args: argparse.Namespace) -> int:
    from gripperd.config_tools import check

    errors = check(args.file)
    for line in errors:
        print(f"gripperd: error: {line}", file=sys.stderr)
    if errors:
        return 2
    print(f"{args.file}: valid")
    return 0


def cmd_config_show(args: argparse.Namespace) -> int:
    from gripperd.config_tools import show

    sys.stdout.write(show(args.config, args.json))
    return 0


def cmd_schemas(args: argparse.Namespace) -> int:
    from gripperd import schemas

    if args.check:
        stale = schemas.stale(args.docs)
        for p in stale:
            print(f"gripperd: stale: {p} (run 'gripperd schemas')", file=sys.stderr)
        return 1 if stale else 0
    for p in schemas.write(args.docs):
        print(f"wrote {p}")
    return 0


def cmd_completion(args: argparse.Namespace) -> int:
    from gripperd.completion import script

    sys.stdout.write(script(args.shell, build_parser(), "gripperd"))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="gripperd", description="LQG force control of the FT-G100 microgripper bench.")
    parser.add_argument("--version", action="version", version=f"gripperd {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND",
                                parser_class=_Parser)

    def add(name: str, func: Callable[[argparse.Namespace], int], help_: str
            ) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help_, description=help_)
        p.add_argument("--config", type=Path, default=None, metavar="FILE",
                       help=f"configuration file (default: ${ENV_CONFIG}, else "
                            f"{DEFAULT_CONFIG.name})")
        p.set_defaults(func=func)
        return p

    p = add("run", cmd_run, "the daemon: the 20 kHz loop, commands and telemetry over ZeroMQ")
    p.add_argument("--seconds", type=float, default=None,
                   help="stop after this long (default: until SIGTERM/SIGINT)")
    p.add_argument("--log-level", default="info", choices=["debug", "info", "warning", "error"])
    p.add_argument("--clock", choices=["host", "sim"], default=None,
                   help="override loop.clock: host (20 kHz real time, default of sim.toml) or "
                        "sim (unpaced lockstep, for tests)")

    p = add("latency-test", cmd_latency_test,
            "the bare 20 kHz paced loop (no plant): lateness histogram and figures")
    p.add_argument("--seconds", type=float, default=10.0, help="how long (default 10 s)")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")

    p = sub.add_parser("keygen", help="write a CURVE key pair (NAME.key, NAME.key_secret)",
                       description="write a CURVE key pair for tcp endpoints")
    p.add_argument("--dir", type=Path, required=True, help="where to write the key files")
    p.add_argument("--name", default="gripperd", help="file name stem (default: gripperd)")
    p.set_defaults(func=cmd_keygen)

    p = add("design", cmd_design, "model, gains and closed-loop figures of the LQG design")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--show-tick", action="store_true",
                   help="print the tick code generated from the design (compensator and the "
                        "fused GRIP step) instead of the report")
    p.add_argument("--measure-delay", action="store_true",
                   help="measure the bench DAQ's transport delay (HV disarmed) and design for it")
    p.add_argument("--model", type=Path, default=None, metavar="PROPOSAL.toml",
                   help="design on this [published_model] proposal (gripperctl identify --out) "
                        "instead of the configured model, validated strictly")

    # handled in main() before parsing: listed here for --help only
    sub.add_parser("emulate", help="the DAQ emulator on a pty, backed by the simulated rig "
                                   "(`gripperd emulate --help`)")

    p = sub.add_parser("config", help="check a configuration file; show the merged one",
                       description="check a configuration file; show the merged one")
    config_sub = p.add_subparsers(dest="config_command", required=True, metavar="ACTION",
                                  parser_class=_Parser)
    p = config_sub.add_parser("check", help="validate FILE with its extends chain: one line "
                              "per error, exit status 2 when invalid")
    p.add_argument("file", type=Path, metavar="FILE", help="the configuration file")
    p.set_defaults(func=cmd_config_check)
    p = config_sub.add_parser("show", help="the merged, validated configuration with every "
                              "default, as TOML (or --json)")
    p.add_argument("--config", type=Path, default=None, metavar="FILE",
                   help=f"configuration file (default: ${ENV_CONFIG}, else "
                        f"{DEFAULT_CONFIG.name})")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.set_defaults(func=cmd_config_show)

    from gripperd.schemas import DOCS_DIR

    p = sub.add_parser("schemas", help="write the JSON Schemas of the protocol and of the "
                       "configuration into docs/", description="write the JSON Schemas of the "
                       "protocol (docs/schemas/) and of the configuration "
                       "(docs/config.schema.json), generated from the pydantic models")
    p.add_argument("--docs", type=Path, default=DOCS_DIR, metavar="DIR",
                   help="the docs directory (default: the source tree's docs/)")
    p.add_argument("--check", action="store_true",
                   help="write nothing; exit 1 naming each file that is missing or stale")
    p.set_defaults(func=cmd_schemas)

    p = sub.add_parser("completion", help="print a shell completion script (bash)",
                       description="print a bash completion script generated from this "
                       "parser: source <(gripperd completion bash)")
    p.add_argument("shell", choices=["bash"], help="the shell")
    p.set_defaults(func=cmd_completion)

    from gripperd.experiments import EXPERIMENTS, help_text

    p = add("simulate", cmd_simulate,
            "run an experiment through the loop engine, lockstep with the simulated rig")
    p.formatter_class = argparse.RawDescriptionHelpFormatter
    p.epilog = "experiments:\n" + help_text()
    p.add_argument("scenario", choices=[e.name for e in EXPERIMENTS], metavar="EXPERIMENT",
                   help="one of: " + ", ".join(e.name for e in EXPERIMENTS) + " (see below)")
    p.add_argument("--seed", type=int, default=None, help="noise seed (default: config sim.seed)")
    p.add_argument("--n", type=int, default=None, metavar="N",
                   help="number of draws, for the experiments that take it")
    p.add_argument("--oracle", action="store_true",
                   help="montecarlo: also the LQG designed on each draw's exact plant, and "
                   "each miss of the default classified reachable or unreachable")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--plot", type=Path, default=None, metavar="FILE.png",
                   help="write the figure to this PNG file")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["emulate"]:  # everything after it belongs to the emulator's own parser
        from gripperd.drivers.emulator import main as emulator_main

        return emulator_main(argv[1:])
    try:
        args = build_parser().parse_args(argv)
        return args.func(args)
    except (ConfigError, UsageError) as exc:
        print(f"gripperd: error: {'; '.join(str(exc).splitlines())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("gripperd: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `gripperd design | head`: the reader left, nothing to report
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # so the interpreter's final flush stays quiet
        return 141


if __name__ == "__main__":
    sys.exit(main())
