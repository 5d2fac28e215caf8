"""Command-line building blocks shared by the commands (``check``, ``run``, ``calibrate``).

Only :mod:`bsdfcheck.cli` composes the parser; the commands defined outside it (``calibrate``)
take their shared flags from here, so that nothing imports the CLI module itself.
"""

from __future__ import annotations

import argparse

from .errors import BadInputError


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
