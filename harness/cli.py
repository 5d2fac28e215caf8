"""The ``bsdfcheck`` command line: the one place that composes a run.

Commands (in this order in ``--help``): ``check`` (one adapter, materials and incident
directions from flags), ``run`` (a TOML plan), ``list-checks``, ``db``, ``report``,
``dashboard``, ``calibrate``, ``new-adapter`` (an adapter skeleton, :mod:`bsdfcheck.new_adapter`),
``serve``, ``token``, ``project`` (the verification service, :mod:`bsdfcheck.service`) and
``scene`` (a plan from a Mitsuba 3 or pbrt-v4 scene, :mod:`bsdfcheck.scenes`; ``--run`` runs it through
:func:`execute_plan` like ``run``).
``check`` and ``run`` build a :class:`~bsdfcheck.plans.Plan` and share everything after parsing:
:func:`execute_plan` runs it with :func:`bsdfcheck.runner.run_plan` and hands the finished run to
:data:`OUTPUTS`, in order:

1. ``budget`` (``--budget``): before the run it chooses the sample count (a new plan and a
   :class:`~bsdfcheck.budget.BudgetRecord`); after it, a new run whose results carry what it bought;
2. ``gate`` (``--baseline``, ``--baseline-db``, ``--fail-on``, ``--retest-failures``): a new run
   with re-tests and baseline classes, and its :class:`~bsdfcheck.gate.GateReport`, whose exit
   code replaces the default one;
3. ``json`` (``--json``);
4. ``db`` (``--db``, ``--commit``, ``--branch``; stores the gate report);
5. ``github`` (annotations and step summary on GitHub Actions, ``--summary-md``);
6. ``junit`` (``--junit``);
7. ``report`` (``--report``; a failure is a warning and never changes the exit code);
8. ``upload`` (``--upload URL``, ``--upload-id``; :mod:`bsdfcheck.service.client`): the run, and the
   report folder written just before, sent to ``bsdfcheck serve``; a failed upload exits 2 after the
   other outputs, as ``--db`` does.

Each output is a function ``write(finished) -> Outcome | None`` of a frozen :class:`Finished`
(the run, the parsed options, and what the earlier outputs returned); nothing is mutated to pass
state on. Every output gets its chance even when one fails; a failed output makes the exit
code 2 (or its error's own code) once all have run, unless the run already exits 3.

Building the parser imports no heavy library (SQLAlchemy, pyvista, scipy.stats, pyopencl): the
command and output functions import what they need when they run. See docs/architecture.md.

Exit codes (:data:`bsdfcheck.errors.EXIT_CODES`, docs/exit-codes.md): 0 all passed, 1 a check failed,
2 bad input (also: an output such as --junit or --db could not be written; the other outputs are
still written), 3 adapter error, 4 internal error (a bug in bsdfcheck), 130 interrupted.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from . import __version__, budget, calibrate, db_cli, gate, github, junit, new_adapter
from .cli_args import (
    add_device_argument,
    add_executor_arguments,
    add_target_arguments,
    apply_chunk_samples,
    is_local_executor,
    open_executor,
    target_wi,
)
from .console import SampleProgress, safe_stdout
from .errors import (
    EXIT_ADAPTER,
    EXIT_BAD_INPUT,
    EXIT_CODES,
    EXIT_FAILED,
    EXIT_INTERNAL,
    EXIT_INTERRUPTED,
    EXIT_OK,
    AdapterError,
    BadInputError,
    BsdfcheckError,
    show_backend_warnings,
)
from .reports import cli as reports_cli
from .reports import dashboard
from .results import CheckResult, RunResult, Status
from .runner import interrupt_signals
from .safetext import safe_line, say
from .service import commands as service_commands

if TYPE_CHECKING:
    from .budget import BudgetRecord
    from .gate import GateReport
    from .plans import Plan


# --- outputs ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Finished:
    """What an output sees: the finished run, the parsed options, and what earlier outputs returned.

    Attributes
    ----------
    run : RunResult
        The run as the previous outputs left it (the budget and the gate return new runs).
    args : argparse.Namespace
        The parsed command line (read, never written).
    budget : BudgetRecord or None
        The budget output's record (``--budget``), chosen before the run.
    gate : GateReport or None
        The gate output's report, for the outputs after it.
    """

    run: RunResult
    args: argparse.Namespace
    budget: BudgetRecord | None = None
    gate: GateReport | None = None


@dataclass(frozen=True)
class Outcome:
    """What an output produced.

    ``exit_code`` replaces the run's default exit code (the gate's); ``run`` and ``gate`` are the
    new run and the gate report the later outputs get.
    """

    exit_code: int | None = None
    run: RunResult | None = None
    gate: GateReport | None = None


@dataclass(frozen=True)
class Output:
    """One output of ``check`` and ``run``: its flags and the function that writes it."""

    name: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    write: Callable[[Finished], Outcome | None]


def _add_json_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", metavar="PATH", help="write the results as JSON")


def _budget_output(f: Finished) -> Outcome | None:
    if f.budget is None:
        return None
    return Outcome(run=budget.annotate(f.run, f.budget, quiet=f.args.quiet))


def _gate_output(f: Finished) -> Outcome:
    a = f.args
    if a.baseline and a.baseline_db:
        raise BadInputError("--baseline/--baseline-db", (a.baseline, a.baseline_db), "one of them, not both")
    baseline, source = None, None
    if a.baseline:
        baseline, source = gate.load_baseline_json(a.baseline), str(a.baseline)
    elif a.baseline_db:
        from . import db

        rows, source = db.baseline_rows(a.baseline_db, branch=a.baseline_branch)
        if rows is None:
            on = f" on branch {a.baseline_branch}" if a.baseline_branch else ""
            say(f"bsdfcheck gate: no baseline run in the database{on} yet: every failure counts as new", flush=True)
        else:
            baseline = gate.baseline_from_rows(rows)
    run, report = gate.gate(f.run, fail_on=a.fail_on or "new", baseline=baseline, baseline_source=source,
                            retest_failed=a.retest_failures,
                            inconclusive_fails=bool(getattr(a, "fail_on_inconclusive", False)))
    return Outcome(exit_code=report.exit_code, run=run, gate=report)


def _json_output(f: Finished) -> None:
    if f.args.json:
        f.run.write_json(f.args.json)


def _db_output(f: Finished) -> None:
    if f.args.db:
        db_cli.record(f.run, f.args.db, commit=f.args.commit, branch=f.args.branch,
                      report_path=str(f.args.report) if f.args.report else None,
                      gate=f.gate.to_dict() if f.gate is not None else None)


def _github_output(f: Finished) -> None:
    github.write_github(f.run, summary_md=f.args.summary_md, report_path=f.args.report,
                        plan_path=getattr(f.args, "plan", None), gate=f.gate)


def _junit_output(f: Finished) -> None:
    if f.args.junit:
        junit.write_junit(f.run, f.args.junit, counted=None if f.gate is None else f.gate.counted)


def _report_output(f: Finished) -> None:
    if f.args.report:
        reports_cli.write_report_output(f.run, f.args.report)


def _upload_output(f: Finished) -> None:
    service_commands.upload_output(f.run, f.args)


#: The outputs of ``check`` and ``run``, in the order their flags appear and they run.
OUTPUTS: tuple[Output, ...] = (
    Output("budget", budget.add_arguments, _budget_output),
    Output("gate", gate.add_arguments, _gate_output),
    Output("json", _add_json_arguments, _json_output),
    Output("db", db_cli.add_arguments, _db_output),
    Output("github", github.add_arguments, _github_output),
    Output("junit", junit.add_arguments, _junit_output),
    Output("report", reports_cli.add_arguments, _report_output),
    Output("upload", service_commands.add_upload_arguments, _upload_output),
)


def write_outputs(
    run: RunResult,
    args: argparse.Namespace,
    budget_record: BudgetRecord | None = None,
    outputs: Sequence[Output] = OUTPUTS,
) -> int:
    """Hand the finished run to every output in order; returns the exit code."""
    code = exit_code_for(run)
    finished = Finished(run=run, args=args, budget=budget_record)
    output_error: int | None = None
    for out in outputs:
        try:
            outcome = out.write(finished)
        except BsdfcheckError as exc:
            say(f"bsdfcheck: error: the {out.name} output failed: {exc}", file=sys.stderr)
            output_error = output_error or exc.exit_code
            continue
        except Exception as exc:  # noqa: BLE001 - an output that cannot be written is reported, not raised
            if os.environ.get("BSDFCHECK_DEBUG"):
                raise
            say(f"bsdfcheck: error: the {out.name} output failed: {type(exc).__name__}: {exc}", file=sys.stderr)
            output_error = output_error or EXIT_BAD_INPUT
            continue
        if outcome is None:
            continue
        if outcome.exit_code is not None:
            code = outcome.exit_code
        finished = dataclasses.replace(
            finished,
            run=finished.run if outcome.run is None else outcome.run,
            gate=finished.gate if outcome.gate is None else outcome.gate,
        )
    if output_error is not None and code in (EXIT_OK, EXIT_FAILED):
        code = output_error
    return code


# --- running a plan -----------------------------------------------------------------------------
def _progress(planned: list[int], enabled: bool) -> SampleProgress | None:
    """The run's progress bar in samples (``planned``: each task's samples), on a terminal only."""
    if not enabled or not sys.stderr.isatty():
        return None
    try:
        from tqdm import tqdm
    except ImportError:
        return None
    # miniters=1: tqdm's default (dynamic) learns from the first step how many samples to wait for before
    # it redraws; a first check that reported 1e7 samples at once would then hold the bar still for the
    # next 1e7. Redrawn at most every mininterval seconds (0.1 s) still.
    bar = tqdm(total=sum(planned), unit="sample", unit_scale=True, file=sys.stderr, leave=False, miniters=1,
               **_unsized_terminal(sys.stderr))
    return SampleProgress(bar, planned)


def _unsized_terminal(stream: Any) -> dict[str, int]:
    """tqdm's ``ncols`` / ``nrows`` where the terminal of ``stream`` reports no size (0 columns or 0 rows: a
    pty whose size is not set yet, as ``docker exec -t`` or ``pty.fork`` make one): at 0 rows tqdm draws
    nothing at all, at 0 columns a bar without its meter. ``shutil.get_terminal_size``'s answer stands in
    (``COLUMNS`` / ``LINES``, else 80 x 24); a terminal that reports its size keeps tqdm's own reading."""
    import shutil

    try:
        size = os.get_terminal_size(stream.fileno())
    except (AttributeError, ValueError, OSError):
        return {}
    fallback = shutil.get_terminal_size()
    out = {}
    if size.columns <= 0:
        out["ncols"] = fallback.columns
    if size.lines <= 0:
        out["nrows"] = fallback.lines
    return out


#: The tag of each status on a result line (never PASS for anything but ``passed``).
TAGS = {Status.PASSED: "PASS", Status.FAILED: "FAIL", Status.ERROR: "ERROR", Status.INCONCLUSIVE: "INCONC",
        Status.NOT_APPLICABLE: "N/A"}
#: How the summary line names the statuses other than ``passed`` (JSON ``summary`` keys).
_SUMMARY_WORDS = (("failed", "failed"), ("errors", "adapter errors"), ("inconclusive", "inconclusive"),
                  ("not_applicable", "not applicable"))


def _fmt(r: CheckResult) -> str:
    wi = f"wi=({r.wi.get('theta_deg'):g},{r.wi.get('phi_deg'):g})"
    tag = TAGS.get(r.status, r.status.upper())
    p = "" if r.p_value is None else f" p={r.p_value:.3g}"
    mde = "" if r.min_detectable_effect is None else f" mde_w={r.min_detectable_effect:.2g}"
    why = f"  -- {r.reason}" if r.status is not Status.PASSED else ""
    if r.status is not Status.PASSED and not r.reason:
        why = f"  -- {r.status.value.replace('_', ' ')} (no reason given)"
    return f"{tag:6s} {r.check:12s} {r.material_spec or r.material} {wi} N={r.samples:.3g}{p}{mde} " \
           f"({r.runtime_s:.2f}s){why}"


def summary_line(run: RunResult, alpha: float, n_statistical: int) -> str:
    """The final line of ``check``/``run``: checks passed (``passed`` only), the count of every
    other status that occurred, the interruption, the run time and the corrected alpha."""
    counts = run.counts()
    parts = [f"{counts['passed']}/{len(run.results)} checks passed"]
    parts += [f"{counts[key]} {words}" for key, words in _SUMMARY_WORDS if counts.get(key)]
    stop = f"; {run.interrupt_reason or 'run interrupted'}" if run.interrupted else ""
    return (f"bsdfcheck: {', '.join(parts)}{stop} in {run.runtime_s:.1f}s; "
            f"alpha={alpha:g} Sidak-corrected over {n_statistical} tests")


def exit_code_for(run: RunResult) -> int:
    """Default exit code of a finished run."""
    if run.has_error:
        return EXIT_ADAPTER
    return EXIT_OK if run.passed else EXIT_FAILED


def execute_plan(plan: Plan, args: argparse.Namespace, budget_record: BudgetRecord | None = None,
                 extra_outputs: Sequence[Output] = ()) -> int:
    """Run a plan, write the outputs, print a summary, return the exit code.

    ``budget_record``: a budget already applied to ``plan`` (``scene --budget`` splits it per case);
    ``extra_outputs`` run after :data:`OUTPUTS` (the scene view of ``scene --run --report``).
    """
    from .executor import cap_jobs
    from .runner import RunInterrupted, local_pool, plan_checks, preflight, run_plan, stop_executor

    if getattr(args, "device", None) is not None:
        from .plans import plan_with_device

        plan = plan_with_device(plan, args.device)
    db_cli.check_before_run(args, plan)  # values the database would refuse: exit 2 before the run
    service_commands.check_upload_before_run(args)
    local = is_local_executor(args)
    jobs = 1 if not local else cap_jobs(
        args.jobs or 1, warn=lambda msg: print(f"bsdfcheck: {msg}", file=sys.stderr, flush=True))
    bar: list[SampleProgress | None] = [None]
    interrupted = False
    # The worker pool (--jobs N, --task-timeout) is made before the preflight: its fork server
    # imports the modules while this process constructs the adapters.
    with local_pool(jobs if local else 1, args.task_timeout if local else None, plan_checks(plan)) as pool:
        for line in preflight(plan):
            say(f"bsdfcheck: {line}", file=sys.stderr, flush=True)
        if budget_record is None and args.budget is not None:
            plan, budget_record = budget.budget_plan(plan, budget.parse_budget(args.budget), quiet=args.quiet)

        def on_start(total: int) -> None:
            bar[0] = _progress([t.samples for t in plan.tasks()], not args.no_progress)

        def on_task_progress(i: int, m: int) -> None:
            if bar[0] is not None:
                bar[0].advance(m, task=i)

        def on_result(r: CheckResult) -> None:
            if bar[0] is not None:
                bar[0].finished()
            if not args.quiet:
                line = _fmt(r)
                if bar[0] is not None:
                    bar[0].write(safe_line(line))
                else:
                    say(line, flush=True)

        plan = apply_chunk_samples(plan, args)
        try:
            with open_executor(args) as executor:
                # In-process runs share a memo of seed-independent work (chi2's cell integrals, the weak
                # furnace's integrals per material and direction, stability's fixed probe rows per plan
                # material: CheckContext.memo); workers cannot share one, each keeps its own (executor.worker_memo).
                in_process = executor is None and pool is None
                if in_process:
                    crash_tracebacks()
                run = run_plan(plan, executor=executor if pool is None else pool, jobs=jobs, on_start=on_start,
                               on_result=on_result, on_task_progress=on_task_progress, check_adapters=False,
                               memo={} if in_process else None)
        except RunInterrupted as exc:
            run, interrupted = exc.partial, True
            if pool is not None:  # stop the workers now, not when their tasks end
                stop_executor(pool)
        finally:
            if bar[0] is not None:
                bar[0].close()
    code = write_outputs(run, args, budget_record, outputs=OUTPUTS + tuple(extra_outputs))
    say(summary_line(run, plan.alpha, plan.n_statistical), flush=True)
    return EXIT_INTERRUPTED if interrupted else code


def crash_tracebacks() -> None:
    """In-process runs (``--jobs 1``): a crash in native adapter code (a segfault in a ``lib:``
    library, Mitsuba, a C extension) prints the Python stack of every thread (:mod:`faulthandler`),
    which names the adapter call and the check that made it.

    Such a crash cannot be contained in the process it happens in (after SIGSEGV the interpreter's
    state is undefined): ``--jobs 2`` or ``--task-timeout`` run the tasks in worker processes, where a
    crash turns only its own task into an adapter error (docs/adapters.md, "Crashes").
    """
    import faulthandler

    if faulthandler.is_enabled():  # e.g. under pytest, which installs its own
        return
    try:
        faulthandler.enable(file=sys.stderr, all_threads=True)
    except (AttributeError, ValueError, OSError):  # stderr without a file descriptor
        pass


# --- commands -----------------------------------------------------------------------------------
def plan_from_check_args(args: argparse.Namespace) -> Plan:
    """Build the plan of a ``check`` command from its flags."""
    from .plans import parse_alpha, parse_checks, parse_grid, parse_samples, plan_from_dict

    wi = target_wi(args)
    options: dict[str, Any] = {"statistic": args.statistic}
    if args.grid:
        options["grid"] = parse_grid(args.grid, "--grid")
    d = {
        "name": "check",
        "adapter": args.adapter,
        "materials": args.material,
        "wi": wi,
        "checks": parse_checks(args.checks, "--checks"),
        "samples": parse_samples(args.samples, "--samples"),
        "seed": args.seed,
        "alpha": parse_alpha(args.alpha, "--alpha"),
        "options": options,
        "strict_material": bool(getattr(args, "strict_material", False)),
    }
    check_seed(args.seed)
    try:
        return plan_from_dict(d)
    except BadInputError as exc:  # name the flag, not the plan key the flags were turned into
        if exc.parameter.startswith("materials"):
            raise BadInputError("--material" + exc.parameter[len("materials"):], exc.value, exc.allowed) from None
        raise


def check_seed(seed: int) -> None:
    """``--seed`` is a run seed in ``0 .. 2**64 - 1`` (exit 2 otherwise)."""
    from .executor import SEED_MAX

    if not 0 <= seed <= SEED_MAX:
        raise BadInputError("--seed", seed, "an integer in 0..2**64-1")


def _task_timeout(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"invalid --task-timeout = {text!r}; allowed: a number of seconds > 0")
    return value


def _cmd_check(args: argparse.Namespace) -> int:
    return execute_plan(plan_from_check_args(args), args)


def _cmd_run(args: argparse.Namespace) -> int:
    from .plans import load_plan, parse_samples

    plan = load_plan(args.plan)
    if args.samples is not None:
        n = parse_samples(args.samples, "--samples")
        plan = dataclasses.replace(plan, cases=[dataclasses.replace(c, samples=n) for c in plan.cases])
    if args.seed is not None:
        check_seed(args.seed)
        plan = dataclasses.replace(plan, seed=args.seed)
    if args.strict_material:
        plan = dataclasses.replace(plan, strict_material=True)
    return execute_plan(plan, args)


def _cmd_devices(args: argparse.Namespace) -> int:
    """``bsdfcheck devices``: the OpenCL platforms and devices, with the indexes ``--device`` takes."""
    import json

    try:
        from bsdfcheck.reference_impl.opencl_backend import list_devices

        devices = list_devices()
    except ImportError:
        devices = []
    if args.json:
        say(json.dumps(devices, indent=2))
        return EXIT_OK
    if not devices:
        say("no OpenCL device (pyopencl missing or no platform installed): the reference adapter runs its numpy "
            "path; --device auto and cpu work, gpu and an index exit 2")
        return EXIT_OK
    say(f"{'index':>5}  {'kind':4}  {'fp64':4}  {'units':>5}  {'memory':>9}  platform / device")
    for d in devices:
        say(f"{d['index']:>5}  {d['kind']:4}  {'yes' if d['fp64'] else 'no':4}  {d['compute_units']:>5}  "
            f"{d['global_mem_bytes'] / 2**30:>5.1f} GiB  {d['platform']} / {d['name']}")
    say("select one with --device INDEX, or --device cpu|gpu (the first of that kind, float64 devices first)")
    return EXIT_OK


def _cmd_list_checks(_args: argparse.Namespace) -> int:
    from .checks import REGISTRY

    for name, spec in sorted(REGISTRY.items()):
        say(f"{name:14s} {spec.description}")
    return EXIT_OK


def _add_run_arguments(p: argparse.ArgumentParser) -> None:
    """The flags ``check`` and ``run`` share: execution, then every output's, in :data:`OUTPUTS` order."""
    p.add_argument("--jobs", type=int, default=None,
                   help="worker processes (default 1: in-process; at most the usable CPUs; with --executor dask "
                        "the LocalCluster's workers, default one per CPU)")
    p.add_argument("--task-timeout", type=_task_timeout, default=None, metavar="SECONDS",
                   help="kill a task running longer and report it as an adapter error (tasks then run in "
                        "worker processes, also with --jobs 1)")
    add_device_argument(p)
    p.add_argument("--quiet", action="store_true", help="print only the summary line")
    p.add_argument("--no-progress", action="store_true", help="no progress bar even on a terminal")
    p.add_argument("--strict-material", action="store_true",
                   help="material keys the adapter does not read are an error (exit 2, before the run) "
                        "instead of a warning")
    add_executor_arguments(p)
    for out in OUTPUTS:
        out.add_arguments(p)


# --- scene: a plan from a Mitsuba 3 or pbrt-v4 scene (docs/scenes.md) ---------------------------
def _defines(items: Sequence[str] | None) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        if not sep or not name.strip():
            raise BadInputError("-D", item, "name=value (a Mitsuba $variable)")
        out[name.strip()] = value
    return out


def _scene_budget(cases: list, plan: Plan, seconds: float, coverage: dict[str, float], tasks: dict[str, int],
                  floor: int, lam: float) -> tuple[dict, BudgetRecord]:
    """``scene --budget``: bsdfcheck.budget's pilot on the floor plan, then the coverage split that fits."""
    from .scenes.budget import split_for_seconds

    record = budget.choose_samples(plan, seconds)
    case_ids = [c.bsdf.id for c in cases for _ in range(2 if c.diff else 1)]

    def cost(samples: dict[str, int]) -> float:
        total = 0.0
        for key, fit in record.fits.items():
            ci = int(key.split(":", 1)[0][len("case"):])
            total += fit["tasks"] * (fit["fixed_s"] + fit["per_sample_s"] * samples[case_ids[ci]])
        return total

    left = budget.SAFETY * (seconds - record.pilot_s)
    shares = split_for_seconds(coverage, tasks, left, cost, floor, lam)
    predicted = cost({i: s.samples for i, s in shares.items()})
    new = dataclasses.replace(record, samples=sum(s.total for s in shares.values()), predicted_s=predicted,
                              fits_budget=bool(predicted <= left))
    return shares, new


def _cmd_scene(args: argparse.Namespace) -> int:
    import tomllib

    from .checks import REGISTRY
    from .fileio import write_text_atomic
    from .plans import parse_alpha, parse_checks, parse_samples, plan_from_dict
    from .scenes.budget import floor_samples, noncentrality, split_budget
    from .scenes.plan import materials_table, plan_document, scene_cases
    from .scenes.read import read_scene
    from .statistics import sidak

    if args.budget is not None and args.samples is not None:
        raise BadInputError("--budget/--samples", (args.budget, args.samples), "one of them, not both")
    if not (math.isfinite(args.min_effect) and 0 < args.min_effect < 10):
        raise BadInputError("--min-effect", args.min_effect, "a Cohen's w in (0, 10)")
    check_seed(args.seed)
    alpha = parse_alpha(args.alpha, "--alpha")
    checks = tuple(parse_checks(args.checks, "--checks"))
    scene = read_scene(args.scene, _defines(args.define), adapter=args.adapter)
    cases = scene_cases(scene, checks)
    tested = [c for c in cases if not c.skipped]
    n_stat = sum(len(c.wi) * sum(1 for ch in c.checks if REGISTRY[ch].statistical) for c in tested)
    alpha_test = sidak(alpha, max(n_stat, 1))
    lam = noncentrality(alpha_test)
    floor = floor_samples(args.min_effect, alpha_test)
    coverage = {c.bsdf.id: c.bsdf.coverage for c in tested}
    tasks = {c.bsdf.id: c.tasks for c in tested}
    name = f"scene-{os.path.splitext(os.path.basename(args.scene))[0]}"
    record = None
    if not tested:
        say(materials_table(scene, cases, {}))
        raise BadInputError("scene", args.scene, "a scene with a BSDF bsdfcheck can test (see the table; "
                                                 "--adapter names your renderer's adapter for its materials)")
    if args.budget is not None:
        seconds = budget.parse_budget(args.budget)
        floor_text = plan_document(scene, cases, split_budget(coverage, tasks, 0, floor, lam), name=name,
                                   seed=args.seed, alpha=alpha)
        floor_plan = plan_from_dict(tomllib.loads(floor_text), name=name)
        shares, record = _scene_budget(tested, floor_plan, seconds, coverage, tasks, floor, lam)
        note = (f"budget {seconds:g} s: {record.samples:,} samples split by pixel coverage "
                f"(pilot {record.pilot_s:.1f} s, predicted {record.predicted_s:.1f} s)")
    else:
        n_tasks = sum(tasks.values())
        total = parse_samples(args.samples, "--samples") if args.samples is not None else 2 * floor * n_tasks
        shares = split_budget(coverage, tasks, total, floor, lam)
        how = "--samples" if args.samples is not None else "default: twice the floors"
        note = f"samples: {total:,} over every check and wi ({how}), split by pixel coverage"
    text = plan_document(scene, cases, shares, name=name, seed=args.seed, alpha=alpha, min_effect=args.min_effect,
                         budget_note=note)
    table = materials_table(scene, cases, shares)
    plan = plan_from_dict(tomllib.loads(text), name=name)  # what `bsdfcheck run` would read
    if args.output:
        write_text_atomic(args.output, text)
        say(table)
        say(f"bsdfcheck: plan written to {args.output} ({len(plan.cases)} cases; {note})", flush=True)
    elif args.run:
        say(table, flush=True)
    else:  # the table as TOML comments, then the plan: `bsdfcheck scene S > plan.toml` works
        say("\n".join(f"# {line}" for line in table.splitlines()) + "\n" + text)
    if not args.run:
        return EXIT_OK
    run_args = argparse.Namespace(**{**vars(args), "budget": None, "plan": args.output})
    view = Output("scene view", lambda p: None, lambda f: _scene_view_output(f, scene, tested, plan))
    return execute_plan(plan, run_args, budget_record=record, extra_outputs=(view,))


def _scene_view_output(f: Finished, scene: Any, cases: list, plan: Plan) -> None:
    """``scene --run --report DIR``: the id image coloured by each BSDF's verdict (reports.scene_view)."""
    if not f.args.report or scene.id_image is None:
        return
    from .reports.scene_view import SceneEntry, write_scene_view
    from .scenes.plan import bsdf_verdicts

    verdicts = bsdf_verdicts(cases, plan, f.run)
    entries = []
    for b in scene.bsdfs:
        v, why = verdicts.get(b.id, ("not tested", "not in the plan"))
        entries.append(SceneEntry(b.id, b.kind, b.coverage, v, why))
    page = write_scene_view(f.args.report, scene.id_image, entries, title=os.path.basename(scene.path))
    from .reports.report import link_scene_view

    link_scene_view(f.args.report, page.name)
    say(f"bsdfcheck: scene view written to {page}", flush=True)


def _add_scene_command(sub: argparse._SubParsersAction) -> None:
    ps = sub.add_parser("scene", help="a plan from a Mitsuba 3 or pbrt-v4 scene: its BSDFs, from its directions "
                                      "(docs/scenes.md)")
    ps.add_argument("scene", help="the scene file (.xml: Mitsuba 3; .pbrt: pbrt-v4)")
    ps.add_argument("-o", "--output", default=None, metavar="PLAN", help="write the plan here (default: stdout)")
    ps.add_argument("--samples", default=None, help="total samples over every check and wi, split by coverage")
    ps.add_argument("-D", dest="define", action="append", default=[], metavar="NAME=VALUE",
                    help="a Mitsuba $variable (repeatable)")
    ps.add_argument("--adapter", default=None, metavar="SPEC",
                    help="the adapter for the materials that are not reference models (pbrt-v4 scenes)")
    ps.add_argument("--checks", default=",".join(("chi2", "pdf-integral", "weight", "reciprocity")),
                    help="checks of each case (default chi2,pdf-integral,weight,reciprocity)")
    ps.add_argument("--min-effect", type=float, default=0.05, metavar="W",
                    help="floor: every visible BSDF gets the samples for chi2 to detect this Cohen's w (default 0.05)")
    ps.add_argument("--seed", type=int, default=1, help="the plan's seed")
    ps.add_argument("--alpha", default=0.01, help="the plan's family-wise significance")
    ps.add_argument("--run", action="store_true", help="run the plan like `bsdfcheck run` (its output flags below)")
    _add_run_arguments(ps)
    ps.set_defaults(func=_cmd_scene)


def _add_check_command(sub: argparse._SubParsersAction) -> None:
    pc = sub.add_parser("check", help="check one adapter on materials and incident directions")
    add_target_arguments(pc)
    pc.add_argument("--grid", default=None, help="chi2 histogram resolution NPHIxNZ (default 100x50)")
    pc.add_argument("--statistic", choices=("pearson", "g"), default="pearson", help="chi2 statistic")
    _add_run_arguments(pc)
    pc.set_defaults(func=_cmd_check)


def _add_run_command(sub: argparse._SubParsersAction) -> None:
    pr = sub.add_parser("run", help="run a TOML plan file")
    pr.add_argument("plan", help="path to plan.toml")
    pr.add_argument("--samples", default=None, help="override the plan's sample counts")
    pr.add_argument("--seed", type=int, default=None, help="override the plan's seed")
    _add_run_arguments(pr)
    pr.set_defaults(func=_cmd_run)


def _add_list_checks_command(sub: argparse._SubParsersAction) -> None:
    pl = sub.add_parser("list-checks", help="list the available checks")
    pl.set_defaults(func=_cmd_list_checks)


def _add_devices_command(sub: argparse._SubParsersAction) -> None:
    pd = sub.add_parser("devices", help="list the OpenCL platforms and devices (the indexes --device takes)")
    pd.add_argument("--json", action="store_true", help="print them as JSON")
    pd.set_defaults(func=_cmd_devices)


#: The commands, in the order ``--help`` lists them.
COMMANDS: tuple[Callable[[argparse._SubParsersAction], None], ...] = (
    _add_check_command,
    _add_run_command,
    _add_list_checks_command,
    _add_devices_command,
    db_cli.add_command,
    reports_cli.add_report_command,
    dashboard.add_dashboard_command,
    calibrate.add_calibrate_command,
    new_adapter.add_new_adapter_command,
    _add_scene_command,
    service_commands.add_serve_command,
    service_commands.add_token_command,
    service_commands.add_project_command,
)


def exit_codes_epilog() -> str:
    """The exit code table of the help text (:data:`bsdfcheck.errors.EXIT_CODES`)."""
    return "exit codes:\n" + "\n".join(f"  {code:<4d}{meaning}" for code, meaning in EXIT_CODES.items())


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of all commands (imports no heavy library)."""
    parser = argparse.ArgumentParser(
        prog="bsdfcheck",
        description="Statistical verification of BSDF importance samplers, pdfs and BRDFs.",
        epilog=exit_codes_epilog(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"bsdfcheck {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add_command in COMMANDS:
        add_command(sub)
    return parser


def start_workers_early(args: argparse.Namespace) -> None:
    """A command that will run worker processes (``--jobs N`` with N > 1, or ``--task-timeout``, on
    the local executor): start their fork server now (:func:`bsdfcheck.executor.start_worker_server`),
    so its imports overlap with the preflight instead of following them; with the imports of the
    checks the command will run where that is known from its flags or plan file (:func:`planned_checks`)."""
    jobs = getattr(args, "jobs", None) or 1
    timeout = getattr(args, "task_timeout", None)
    if jobs <= 1 and timeout is None:
        return
    from .executor import cap_jobs, start_worker_server

    try:
        local = is_local_executor(args)
    except BsdfcheckError:  # a bad --executor: the command reports it
        return
    if local and (cap_jobs(jobs) > 1 or timeout is not None):
        start_worker_server(checks=planned_checks(args))


def planned_checks(args: argparse.Namespace) -> set[str] | None:
    """The checks of a ``check`` command (``--checks``) or of ``run``'s plan file (read here, and
    read again by the command), for the fork server's imports; ``None`` for other commands and
    where the flags or the file are bad (the command reports that)."""
    from .plans import parse_checks

    func = getattr(args, "func", None)
    try:
        if func is _cmd_check:
            return set(parse_checks(args.checks, "--checks"))
        if func is _cmd_run:
            from .plans import load_plan
            from .runner import plan_checks

            return plan_checks(load_plan(args.plan))
    except Exception:  # noqa: BLE001 - only a guess for the imports: the command reports bad input
        return None
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``bsdfcheck`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return EXIT_BAD_INPUT
    code = run_command(func, args)
    if "multiprocessing.forkserver" in sys.modules:
        from .executor import stop_worker_server

        stop_worker_server()  # the command is done with its workers (why: stop_worker_server)
    return code


def run_command(func: Any, args: argparse.Namespace) -> int:
    """Run a parsed command; its exit code, with errors reported on stderr (``EXIT_*`` of :mod:`bsdfcheck.errors`)."""
    try:
        with safe_stdout(), interrupt_signals():  # | head -1 loses nothing; SIGTERM is handled like Ctrl-C
            show_backend_warnings()
            start_workers_early(args)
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
        return EXIT_INTERRUPTED
    except Exception as exc:  # noqa: BLE001 - no traceback for users unless asked
        if os.environ.get("BSDFCHECK_DEBUG"):
            raise
        say(f"bsdfcheck: internal error: {type(exc).__name__}: {exc} (a bug in bsdfcheck; rerun with "
              "BSDFCHECK_DEBUG=1 for the traceback)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
