"""``bsdfcheck new-adapter --lang python|c|cpp DIR``: write a working adapter skeleton into DIR.

The skeleton is a Lambertian lobe plus an anisotropic GGX lobe, chosen by the third random number
(``u[:,0] < 0.5``: diffuse; the adapter declares ``sample_dimension = 3``); ``pdf`` is the 0.5 / 0.5
mixture and ``eval`` the sum of both lobes (docs/math.md sections 2 and 3). It passes every check as
generated. Per language (:data:`LANGUAGES`):

- ``python``: ``adapter.py`` with the adapter class (``--adapter DIR/adapter.py:SkeletonBSDF``);
- ``c``: ``skeleton_bsdf.c`` behind ``bsdfcheck.h`` and a ``Makefile`` building the shared library
  (``--adapter lib:DIR/libskeleton_bsdf.so``);
- ``cpp``: a pbrt-v4-style ``skeleton_bxdf.h`` (``Sample_f`` / ``f`` / ``PDF``), the ``extern "C"``
  shim ``bsdfcheck_shim.cpp`` and a ``CMakeLists.txt`` (``--adapter lib:DIR/build/libskeleton_bxdf.so``).

Each also gets ``README.md`` (how to build it and the exact ``bsdfcheck check`` command that tests
it) and ``plan.toml`` (the same for ``bsdfcheck run``). The templates are package data under
``skeletons/`` (``*.tmpl``; ``{{name}}`` placeholders); ``bsdfcheck.h`` is the one of
``bsdfcheck.adapters.examples``. An existing non-empty DIR is refused (exit 2) unless ``--force``,
which overwrites the skeleton's files and leaves any others alone.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from .errors import EXIT_OK, BadInputError
from .fileio import write_text_atomic
from .safetext import say

MODEL = "skeleton"
CLASS_NAME = "SkeletonBSDF"
MATERIAL = f"{MODEL}:alpha_u=0.3,alpha_v=0.15,diffuse=0.5,specular=0.5"
#: Incident directions (theta in degrees) of the generated command and plan.
WI_THETA = (0, 45, 80)
LIB_SUFFIX = ".dylib" if sys.platform == "darwin" else ".so"


@dataclass(frozen=True)
class Language:
    """One skeleton: its templates (``skeletons/<name>/*.tmpl``), how to build it, its adapter spec.

    ``adapter`` and ``build`` are formats with ``{dir}`` (the absolute, shell-quoted DIR for
    ``build``; the absolute DIR for ``adapter``).
    """

    name: str
    title: str
    adapter: str
    build: str
    files: tuple[tuple[str, str], ...]  # (file name, what it is)
    header: bool  # whether bsdfcheck.h is copied in


LANGUAGES: dict[str, Language] = {
    "python": Language(
        "python", "Python adapter skeleton", f"{{dir}}/adapter.py:{CLASS_NAME}",
        "Nothing to build: bsdfcheck imports `adapter.py` (it needs numpy and bsdfcheck, as bsdfcheck does).",
        (("adapter.py", f"the adapter class `{CLASS_NAME}`"),), header=False),
    "c": Language(
        "c", "C adapter skeleton (`lib:`)", f"lib:{{dir}}/libskeleton_bsdf{LIB_SUFFIX}",
        "```sh\nmake -C {dir}\n```\n\nbuilds `libskeleton_bsdf" + LIB_SUFFIX + "` with the system C compiler "
        "(`CC=clang make` for another).",
        (("skeleton_bsdf.c", "the BSDF behind the C ABI"), ("bsdfcheck.h", "the C ABI (a copy of bsdfcheck's)"),
         ("Makefile", "builds the shared library")), header=True),
    "cpp": Language(
        "cpp", "pbrt-v4 style C++ adapter skeleton (`lib:`)", f"lib:{{dir}}/build/libskeleton_bxdf{LIB_SUFFIX}",
        "```sh\ncmake -S {dir} -B {dir}/build && cmake --build {dir}/build\n```\n\nbuilds "
        "`build/libskeleton_bxdf" + LIB_SUFFIX + "` (C++17).",
        (("skeleton_bxdf.h", "the pbrt-v4-style BxDF (`Sample_f`, `f`, `PDF`)"),
         ("bsdfcheck_shim.cpp", 'the `extern "C"` shim onto the C ABI'),
         ("bsdfcheck.h", "the C ABI (a copy of bsdfcheck's)"), ("CMakeLists.txt", "builds the shared library")),
        header=True),
}


def _template(*parts: str) -> str:
    return resources.files("bsdfcheck").joinpath("skeletons", *parts).read_text(encoding="utf-8")


def _fill(text: str, values: dict[str, str]) -> str:
    for key, value in values.items():
        text = text.replace("{{" + key + "}}", value)
    return text


def check_command(adapter: str, checks: list[str]) -> str:
    """The ``bsdfcheck check`` command line that tests ``adapter`` with ``checks``."""
    wi = ",".join(str(t) for t in WI_THETA)
    return (f"bsdfcheck check --adapter {shlex.quote(adapter)} --material {shlex.quote(MATERIAL)} "
            f"--wi-theta {wi} --samples 1e6 --checks {','.join(checks)}")


def render(lang: str, directory: Path) -> dict[str, str]:
    """The skeleton's files for ``lang`` in ``directory`` (absolute): file name -> text."""
    from .checks import REGISTRY

    spec = LANGUAGES[lang]
    d = str(directory)
    adapter = spec.adapter.format(dir=d)
    checks = sorted(REGISTRY)
    plan_path = shlex.quote(str(directory / "plan.toml"))
    files_list = [*spec.files, ("README.md", "this file"), ("plan.toml", "the test plan (`bsdfcheck run`)")]
    values = {
        "model": MODEL,
        "class_name": CLASS_NAME,
        "material": MATERIAL,
        "lang": lang,
        "title": spec.title,
        "adapter": adapter,
        "adapter_toml": json.dumps(adapter),  # a TOML basic string
        "build": spec.build.format(dir=shlex.quote(d)),
        "check": check_command(adapter, checks),
        "plan_path": plan_path,
        "files": "\n".join(f"- `{name}`: {what}" for name, what in files_list),
        "wi_plan": "[" + ", ".join(f"[{t}, 0]" for t in WI_THETA) + "]",
        "checks_plan": "[" + ", ".join(f'"{c}"' for c in checks) + "]",
    }
    out: dict[str, str] = {}
    for name, _ in spec.files:
        if name == "bsdfcheck.h":
            out[name] = resources.files("bsdfcheck.adapters.examples").joinpath(name).read_text(encoding="utf-8")
        else:
            out[name] = _fill(_template(lang, name + ".tmpl"), values)
    out["README.md"] = _fill(_template("common", "README.md.tmpl"), values)
    out["plan.toml"] = _fill(_template("common", "plan.toml.tmpl"), values)
    return out


def write_skeleton(lang: str, directory: str | Path, force: bool = False) -> list[Path]:
    """Write the ``lang`` skeleton into ``directory``; returns the files written.

    Raises
    ------
    BadInputError
        ``lang`` is not one of :data:`LANGUAGES`, ``directory`` is a file, or it is a non-empty
        directory and ``force`` is not set.
    """
    if lang not in LANGUAGES:
        raise BadInputError("--lang", lang, " | ".join(LANGUAGES))
    d = Path(directory).expanduser().resolve()
    if d.exists() and not d.is_dir():
        raise BadInputError("DIR", str(directory), f"a directory to create or an empty one ({d} is a file)")
    if d.is_dir() and any(d.iterdir()) and not force:
        raise BadInputError("DIR", str(directory), f"a new or empty directory ({d} is not empty; --force "
                                                   "overwrites the skeleton's files in it)")
    files = render(lang, d)
    d.mkdir(parents=True, exist_ok=True)
    written = []
    for name, text in files.items():
        path = d / name
        write_text_atomic(path, text)
        written.append(path)
    return written


def cmd_new_adapter(args: argparse.Namespace) -> int:
    """The command: write the skeleton and say how to build and test it."""
    written = write_skeleton(args.lang, args.dir, force=args.force)
    d = written[0].parent
    say(f"wrote a {args.lang} adapter skeleton (Lambert + GGX, lobe chosen by the third random number) to {d}:")
    for path in written:
        say(f"  {path.name}")
    say(f"build and test it as {d / 'README.md'} says")
    return EXIT_OK


def add_new_adapter_command(sub: argparse._SubParsersAction) -> None:
    """Register ``new-adapter`` on the CLI's subparsers."""
    p = sub.add_parser("new-adapter", help="write a working adapter skeleton (Python, C or C++) into a directory")
    p.add_argument("dir", metavar="DIR", help="the directory to create (must be new or empty unless --force)")
    p.add_argument("--lang", required=True, choices=tuple(LANGUAGES),
                   help="python (one .py file), c (a shared library for lib:) or cpp (pbrt-v4 style C++ for lib:)")
    p.add_argument("--force", action="store_true", help="write into a non-empty DIR, overwriting the skeleton's files")
    p.set_defaults(func=cmd_new_adapter)
