"""Command-line building blocks shared by the commands (``check``, ``run``, ``calibrate``, ``scene``).

Only :mod:`bsdfcheck.cli` composes the parser; the commands defined outside it (``calibrate``)
take their shared flags from here, so that nothing imports the CLI module itself.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
from collections.abc import Iterator
from concurrent.futures import Executor
from typing import TYPE_CHECKING, Any

from .errors import BadInputError

if TYPE_CHECKING:
    from .plans import Plan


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


def float_list(text: str, name: str) -> list[float]:
    """Comma-separated numbers (degrees) of flag ``name``.

    Raises
    ------
    BadInputError
        A part is not a number.
    """
    try:
        return [float(x) for x in str(text).split(",") if x.strip()]
    except ValueError:
        raise BadInputError(name, text, "comma-separated numbers (degrees)") from None


def target_wi(args: argparse.Namespace) -> list[list[float]]:
    """The incident directions of ``--wi-theta`` x ``--wi-phi`` as ``[theta_deg, phi_deg]`` pairs."""
    from .plans import parse_wi

    thetas = float_list(args.wi_theta, "--wi-theta")
    phis = float_list(args.wi_phi, "--wi-phi")
    if not thetas or not phis:
        raise BadInputError("--wi-theta/--wi-phi", (args.wi_theta, args.wi_phi), "at least one angle each")
    for t in thetas:
        parse_wi(t, 0.0, "--wi-theta")
    return [[t, p] for t in thetas for p in phis]


# --- where the tasks run: --executor, --chunk-samples (docs/distributed.md) ----------------------
def _executor_type(text: str) -> Any:
    from .dask_executor import parse_executor

    try:
        return parse_executor(text)
    except BadInputError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_executor_arguments(p: argparse.ArgumentParser) -> None:
    """``--executor local|dask|dask://HOST:PORT`` and ``--chunk-samples N`` (``run``, ``check``,
    ``scene``, ``calibrate``)."""
    p.add_argument("--executor", type=_executor_type, default="local", metavar="local|dask|dask://HOST:PORT",
                   help="where the tasks run: local (default: --jobs processes), dask (a Dask LocalCluster of "
                        "--jobs worker processes, default one per CPU) or the address of a running Dask scheduler "
                        "(docs/distributed.md)")
    p.add_argument("--chunk-samples", default=None, metavar="N",
                   help="draw chi2's samples in chunks of N, each from its own seed, and add the histograms "
                        "(plan option chunk_samples): the same numbers on every executor, and Dask spreads the "
                        "chunks over its workers; default: one stream")


def apply_chunk_samples(plan: Plan, args: argparse.Namespace) -> Plan:
    """``plan`` with option ``chunk_samples`` set on every case from ``--chunk-samples`` (unchanged without it).

    Raises
    ------
    BadInputError
        A value that is not a sample count in the option's range.
    """
    text = getattr(args, "chunk_samples", None)
    if text is None:
        return plan
    from .plans import CHECK_OPTIONS, parse_samples

    n = CHECK_OPTIONS["chunk_samples"].parse(parse_samples(text, "--chunk-samples"), "--chunk-samples")
    cases = [dataclasses.replace(c, options={**c.options, "chunk_samples": n}) for c in plan.cases]
    return dataclasses.replace(plan, cases=cases)


def _device_arg(text: str) -> str | int:
    from .plans import parse_device

    try:
        return parse_device(text, "--device")
    except BadInputError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_device_argument(p: argparse.ArgumentParser) -> None:
    """``--device cpu|gpu|INDEX``: the OpenCL device of the reference kernels (``check``, ``run``,
    ``calibrate``); the command sets it in every case (:func:`bsdfcheck.plans.plan_with_device`)."""
    p.add_argument("--device", type=_device_arg, default=None, metavar="cpu|gpu|INDEX",
                   help="OpenCL device of the reference kernels (default auto: a float64 device first; "
                        "`bsdfcheck devices` lists the indexes; a device that does not exist exits 2)")


def is_local_executor(args: argparse.Namespace) -> bool:
    """Whether ``--executor`` is ``local`` (the default): the runner's own worker processes."""
    from .dask_executor import ExecutorChoice, parse_executor

    given = getattr(args, "executor", None) or "local"
    choice = given if isinstance(given, ExecutorChoice) else parse_executor(str(given))
    return choice.kind == "local"


@contextlib.contextmanager
def open_executor(args: argparse.Namespace) -> Iterator[Executor | None]:
    """The executor ``--executor`` names, closed on exit; ``None`` for ``local`` (the runner makes
    its own from ``--jobs`` and ``--task-timeout``).

    Raises
    ------
    BadInputError
        ``--task-timeout`` with Dask, or a scheduler that does not answer (:func:`make_dask_executor`).
    """
    from .dask_executor import ExecutorChoice, make_dask_executor, parse_executor

    given = getattr(args, "executor", None) or "local"
    choice = given if isinstance(given, ExecutorChoice) else parse_executor(str(given))
    if choice.kind == "local":
        yield None
        return
    if getattr(args, "task_timeout", None) is not None:
        raise BadInputError("--task-timeout", args.task_timeout, "only with --executor local (Dask has no per-task "
                            "time limit)")
    jobs = getattr(args, "jobs", None)
    if jobs is not None and jobs < 1:
        raise BadInputError("--jobs", jobs, "an integer >= 1")
    ex = make_dask_executor(choice, workers=jobs)
    try:
        yield ex
    finally:
        ex.shutdown()
