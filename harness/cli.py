"""The ``bsdfcheck`` command line.

Commands: ``check`` (one adapter, materials and incident directions from flags) and ``run``
(a TOML plan); both build a :class:`~bsdfcheck.plans.Plan` and share everything after parsing.
Outputs (JSON, and the sinks that later modules register: reports, JUnit, database) are
:class:`Sink` objects in :data:`SINKS`.

Exit codes: 0 all passed, 1 a check failed, 2 bad input (also: an output such as --junit or --db
could not be written; the other outputs are still written), 3 adapter error, 130 interrupted.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from . import __version__
from .errors import EXIT_ADAPTER, EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, AdapterError, BadInputError, BsdfcheckError
from .executor import make_executor, run_tasks
from .plans import Plan, load_plan, parse_alpha, parse_checks, parse_samples, parse_wi, plan_from_dict
from .results import CheckResult, RunResult
from .safetext import safe_line, say


@dataclass
class Sink:
    """An output of ``check`` and ``run``: adds its flags, then handles the finished run.

    ``handle(args, run) -> int | None`` may return an exit code that replaces the default one
    (a baseline comparison does); ``None`` keeps it.
    """

    name: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    handle: Callable[[argparse.Namespace, RunResult], int | None]


def _json_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")


def _json_handle(args: argparse.Namespace, run: RunResult) -> None:
    if args.json:
        run.write_json(args.json)


SINKS: list[Sink] = [Sink("json", _json_args, _json_handle)]

#: Functions ``hook(args, plan)`` run before a plan executes (e.g. ``--budget`` sets sample counts).
PLAN_HOOKS: list[Callable[[argparse.Namespace, Plan], None]] = []


def _common_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--jobs", type=int, default=1, help="worker processes (default 1: in-process)")
    p.add_argument("--quiet", action="store_true", help="print only the summary line")
    p.add_argument("--no-progress", action="store_true", help="no progress bar even on a terminal")
    for sink in SINKS:
        sink.add_arguments(p)


def add_target_arguments(
    p: argparse.ArgumentParser,
    samples_help: str = "samples per check (default 1e6)",
    alpha_help: str = "family-wise significance, Sidak-corrected (default 0.01)",
) -> None:
    """The flags that name what to test, shared by ``check`` and ``calibrate``.

    ``--adapter``, ``--material`` (repeatable), ``--wi-theta``, ``--wi-phi``, ``--samples``,
    ``--seed``, ``--checks`` and ``--alpha``.
    """
    p.add_argument(
        "--adapter",
        default="reference",
        help="reference | FILE.py:Class | package.module:Class | mitsuba | exec:PROG | lib:LIB.so | file:SAMPLES.npz",
    )
    p.add_argument(
        "--material",
        action="append",
        required=True,
        help="model:key=value,... e.g. 'ggx:alpha_u=0.2,alpha_v=0.05' (repeatable)",
    )
    p.add_argument("--wi-theta", default="45", help="incident theta in degrees, comma-separated list (default 45)")
    p.add_argument("--wi-phi", default="30", help="incident phi in degrees, comma-separated list (default 30)")
    p.add_argument("--samples", default="1000000", help=samples_help)
    p.add_argument("--seed", type=int, default=1, help="run seed (default 1)")
    p.add_argument("--checks", default="chi2", help="comma-separated check names (default chi2)")
    p.add_argument("--alpha", default="0.01", help=alpha_help)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of all commands."""
    parser = argparse.ArgumentParser(
        prog="bsdfcheck",
        description="Statistical verification of BSDF importance samplers, pdfs and BRDFs.",
        epilog="Exit codes: 0 all passed, 1 a check failed, 2 bad input, 3 adapter error.",
    )
    parser.add_argument("--version", action="version", version=f"bsdfcheck {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    pc = sub.add_parser("check", help="check one adapter on materials and incident directions")
    add_target_arguments(pc)
    pc.add_argument("--grid", default=None, help="chi2 histogram resolution NPHIxNZ (default 100x50)")
    pc.add_argument("--statistic", choices=("pearson", "g"), default="pearson", help="chi2 statistic")
    _common_args(pc)

    pr = sub.add_parser("run", help="run a TOML plan file")
    pr.add_argument("plan", help="path to plan.toml")
    pr.add_argument("--samples", default=None, help="override the plan's sample counts")
    pr.add_argument("--seed", type=int, default=None, help="override the plan's seed")
    _common_args(pr)

    pl = sub.add_parser("list-checks", help="list the available checks")
    pl.set_defaults(command="list-checks")
    for hook in COMMAND_HOOKS:
        hook(sub)
    return parser


#: Functions ``hook(subparsers)`` that add further commands (each sets ``func`` on its parser).
COMMAND_HOOKS: list[Callable[[argparse._SubParsersAction], None]] = []


def _float_list(text: str, name: str) -> list[float]:
    try:
        return [float(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise BadInputError(name, text, "comma-separated numbers (degrees)") from None


def plan_from_check_args(args: argparse.Namespace) -> Plan:
    """Build the plan of a ``check`` command from its flags."""
    thetas = _float_list(args.wi_theta, "--wi-theta")
    phis = _float_list(args.wi_phi, "--wi-phi")
    if not thetas or not phis:
        raise BadInputError("--wi-theta/--wi-phi", (args.wi_theta, args.wi_phi), "at least one angle each")
    for t in thetas:
        parse_wi(t, 0.0, "--wi-theta")
    options = {"statistic": args.statistic}
    if args.grid:
        options["grid"] = args.grid
    d = {
        "name": "check",
        "adapter": args.adapter,
        "materials": args.material,
        "wi": [[t, p] for t in thetas for p in phis],
        "checks": parse_checks(args.checks, "--checks"),
        "samples": parse_samples(args.samples, "--samples"),
        "seed": args.seed,
        "alpha": parse_alpha(args.alpha, "--alpha"),
        "options": options,
    }
    if args.seed < 0:
        raise BadInputError("--seed", args.seed, "an integer >= 0")
    return plan_from_dict(d)


def preflight(plan: Plan) -> None:
    """Construct every adapter once before running: bad materials fail fast (exit 2 or 3)."""
    from bsdfcheck.adapters.loader import load_adapter

    for case in plan.cases:
        for mat in case.materials:
            load_adapter(case.adapter, mat)


def _progress(total: int, enabled: bool):
    if not enabled or not sys.stderr.isatty():
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    return tqdm(total=total, unit="check", file=sys.stderr, leave=False)


def _fmt(r: CheckResult) -> str:
    wi = f"wi=({r.wi.get('theta_deg'):g},{r.wi.get('phi_deg'):g})"
    tag = {"passed": "PASS", "failed": "FAIL", "error": "ERROR"}.get(r.status, r.status.upper())
    p = "" if r.p_value is None else f" p={r.p_value:.3g}"
    mde = "" if r.min_detectable_effect is None else f" mde_w={r.min_detectable_effect:.2g}"
    why = f"  -- {r.reason}" if r.reason and not r.passed else ""
    return f"{tag:5s} {r.check:12s} {r.material_spec or r.material} {wi} N={r.samples:.3g}{p}{mde} " \
           f"({r.runtime_s:.2f}s){why}"


def exit_code_for(run: RunResult) -> int:
    """Default exit code of a finished run."""
    if run.has_error:
        return EXIT_ADAPTER
    return EXIT_OK if run.passed else EXIT_FAILED


def execute_plan(plan: Plan, args: argparse.Namespace) -> int:
    """Run a plan, write outputs through the sinks, print a summary, return the exit code."""
    preflight(plan)
    for hook in PLAN_HOOKS:
        hook(args, plan)
    tasks = plan.tasks()
    bar = _progress(len(tasks), not getattr(args, "no_progress", False))
    done: list[CheckResult] = []

    def on_result(r: CheckResult) -> None:
        done.append(r)
        if bar is not None:
            bar.update(1)
        if not args.quiet:
            line = _fmt(r)
            if bar is not None:
                bar.write(safe_line(line))
            else:
                say(line, flush=True)

    t0 = time.perf_counter()
    created = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    executor = make_executor(args.jobs)
    interrupted = False
    try:
        run_tasks(tasks, executor, on_result)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        executor.shutdown(cancel_futures=True)
        if bar is not None:
            bar.close()
    run = RunResult(
        results=done,
        alpha=plan.alpha,
        n_tests=plan.n_statistical,
        plan=plan.to_dict(),
        harness_version=__version__,
        runtime_s=time.perf_counter() - t0,
        created=created,
    )
    code = exit_code_for(run)
    # Every output gets its chance even when one fails (nothing already recorded is lost); a
    # failed output makes the exit code 2 (or the error's own code) once all have run.
    output_error: int | None = None
    for sink in SINKS:
        try:
            override = sink.handle(args, run)
        except BsdfcheckError as exc:
            say(f"bsdfcheck: error: {exc}", file=sys.stderr)
            output_error = output_error or exc.exit_code
            continue
        except Exception as exc:  # noqa: BLE001 - an output that cannot be written is reported, not raised
            if os.environ.get("BSDFCHECK_DEBUG"):
                raise
            say(f"bsdfcheck: error: the {sink.name} output failed: {type(exc).__name__}: {exc}", file=sys.stderr)
            output_error = output_error or EXIT_BAD_INPUT
            continue
        if override is not None:
            code = override
    if output_error is not None and code in (EXIT_OK, EXIT_FAILED):
        code = output_error
    n_pass = sum(r.passed for r in done)
    say(
        f"bsdfcheck: {n_pass}/{len(done)} checks passed"
        f"{' (interrupted)' if interrupted else ''} in {run.runtime_s:.1f}s; "
        f"alpha={plan.alpha:g} Sidak-corrected over {plan.n_statistical} tests",
        flush=True,
    )
    return 130 if interrupted else code


def _cmd_check(args: argparse.Namespace) -> int:
    return execute_plan(plan_from_check_args(args), args)


def _cmd_run(args: argparse.Namespace) -> int:
    plan = load_plan(args.plan)
    if args.samples is not None:
        n = parse_samples(args.samples, "--samples")
        for c in plan.cases:
            c.samples = n
    if args.seed is not None:
        if args.seed < 0:
            raise BadInputError("--seed", args.seed, "an integer >= 0")
        plan.seed = args.seed
    return execute_plan(plan, args)


def _cmd_list_checks(_args: argparse.Namespace) -> int:
    from .checks import REGISTRY

    for name, spec in sorted(REGISTRY.items()):
        say(f"{name:14s} {spec.description}")
    return EXIT_OK


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``bsdfcheck`` console script; returns the exit code."""
    _load_extensions()
    parser = build_parser()
    args = parser.parse_args(argv)
    handlers = {"check": _cmd_check, "run": _cmd_run, "list-checks": _cmd_list_checks}
    func = getattr(args, "func", None) or handlers.get(args.command)
    if func is None:
        parser.print_help()
        return EXIT_BAD_INPUT
    try:
        return int(func(args))
    except BadInputError as exc:
        say(f"bsdfcheck: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except AdapterError as exc:
        say(f"bsdfcheck: adapter error: {exc}", file=sys.stderr)
        return EXIT_ADAPTER
    except BsdfcheckError as exc:
        say(f"bsdfcheck: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        say("bsdfcheck: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # noqa: BLE001 - no traceback for users unless asked
        if os.environ.get("BSDFCHECK_DEBUG"):
            raise
        say(f"bsdfcheck: internal error: {type(exc).__name__}: {exc} (set BSDFCHECK_DEBUG=1 for details)",
              file=sys.stderr)
        return 4


def _load_extensions() -> None:
    """Import the optional modules that register sinks and commands."""
    import importlib

    for mod in ("bsdfcheck.cli_extensions",):
        try:
            importlib.import_module(mod)
        except ModuleNotFoundError as exc:
            if exc.name != mod:
                raise


if __name__ == "__main__":
    sys.exit(main())
