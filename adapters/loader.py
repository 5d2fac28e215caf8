"""Load an adapter from a spec string.

Specs: ``reference`` (built in), ``path/to/file.py:ClassName``, ``package.module:ClassName``,
and the schemes in :data:`SCHEMES`: ``mitsuba`` (or ``mitsuba:VARIANT``), ``exec:path/to/program``,
``lib:path/to/libfoo.so``, ``file:samples.npz`` (docs/adapters.md).

Every adapter gets its material as a :class:`~bsdfcheck.adapters.protocol.TrackedMaterial`, and
:class:`~bsdfcheck.adapters.protocol.CheckedAdapter` reports the keys it never read (docs/plans.md,
"Material keys"). ``model`` and the keys the harness reads itself count as read; for ``file:`` so
do the reference models' keys (there the material describes the stored samples for the checks).
``exec:`` and ``lib:`` hand the whole material to the renderer, so every key counts as read.

The material's renderer convention is resolved first (a bad ``convention`` or knob value is exit
2); when it has an adapter-side knob (``frame = y-up``, ``eval_includes_cosine = true``) the adapter
object is wrapped in :class:`~bsdfcheck.adapters.convention_wrapper.ConventionAdapter` before
CheckedAdapter wraps it, whatever its kind (docs/adapters.md, "Renderer conventions").
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bsdfcheck.errors import AdapterError, BadInputError, BsdfcheckError
from bsdfcheck.reference_impl.params import (
    COMMON_KEYS,
    HARNESS_KEYS,
    RENDERER_ROUGHNESS_KEYS,
    SHAPE_KEYS,
    MaterialError,
)
from bsdfcheck.reference_impl.renderer_conventions import resolve_convention

from .convention_wrapper import wrap_for_convention
from .protocol import CheckedAdapter, TrackedMaterial, describe_exit

#: Material keys that count as read by every adapter: the model, and the keys the harness reads.
READ_BY_HARNESS = ("model",) + HARNESS_KEYS
#: Further keys that count as read per scheme: a ``file:`` material describes the stored samples
#: (the checks read it: lobe domain, diff reference, ``pdf_source=reference``).
_MODEL_KEYS = (*COMMON_KEYS, *(k for keys in SHAPE_KEYS.values() for k in keys), "shadowing",
               *(k for keys in RENDERER_ROUGHNESS_KEYS.values() for k in keys))
SCHEME_READ = {"file": tuple(dict.fromkeys(_MODEL_KEYS))}

#: An adapter factory: ``factory(argument, material) -> adapter`` (the argument follows ``name:``).
AdapterFactory = Callable[[str, dict[str, Any]], Any]


def _reference(_arg: str, material: dict[str, Any], device: str | int | None = None) -> Any:
    from .reference import ReferenceAdapter

    return ReferenceAdapter(material, device=device)


#: Schemes whose factory takes the OpenCL ``device`` (``--device``) as a keyword.
DEVICE_SCHEMES = ("reference",)


# The external-renderer adapters: each factory imports its module only when used, so a missing
# optional dependency (mitsuba, a compiler-built program) fails only that adapter, clearly.
def _mitsuba(arg: str, material: dict[str, Any]) -> Any:
    from .mitsuba_adapter import MitsubaAdapter

    if arg:
        material["mitsuba_variant"] = arg  # the loader's own copy; not a key the user gave
    return MitsubaAdapter(material)


def _exec(arg: str, material: dict[str, Any]) -> Any:
    from .process import ProcessAdapter

    return ProcessAdapter(arg, material)


def _lib(arg: str, material: dict[str, Any]) -> Any:
    from .clib import SharedLibraryAdapter

    return SharedLibraryAdapter(arg, material)


def _file(arg: str, material: dict[str, Any]) -> Any:
    from .sample_file import SampleFileAdapter

    return SampleFileAdapter(arg, material)


#: Adapter factories by scheme (``name`` or ``name:argument`` specs), the one list of them.
SCHEMES: dict[str, AdapterFactory] = {
    "reference": _reference,
    "mitsuba": _mitsuba,
    "exec": _exec,
    "lib": _lib,
    "file": _file,
}


#: Module prefixes of releases before 0.2, when the folders were top-level import names.
_OLD_PREFIXES = {"harness": "bsdfcheck", "adapters": "bsdfcheck.adapters", "reports": "bsdfcheck.reports",
                 "reference_impl": "bsdfcheck.reference_impl"}


def _import_module(target: str):
    """Import ``target``; a pre-0.2 bsdfcheck path (``adapters.reference``) that no package on
    ``sys.path`` provides is looked up under ``bsdfcheck`` (``bsdfcheck.adapters.reference``)."""
    try:
        return importlib.import_module(target)
    except ModuleNotFoundError as exc:
        head, _, rest = target.partition(".")
        new = _OLD_PREFIXES.get(head)
        if new is None or not (exc.name == head or (exc.name or "").startswith(head + ".")):
            raise
        return importlib.import_module(f"{new}.{rest}" if rest else new)


def load_class(spec: str) -> type:
    """Import ``file.py:Class`` or ``package.module:Class``."""
    target, sep, cls_name = spec.rpartition(":")
    if not sep or not target or not cls_name:
        raise BadInputError("adapter", spec, "reference | path/to/file.py:ClassName | package.module:ClassName")
    try:
        if target.endswith(".py") or "/" in target or "\\" in target:
            path = Path(target).expanduser().resolve()
            if not path.is_file():
                raise BadInputError("adapter", spec, f"an existing Python file (no file at {path})")
            mod_name = f"bsdfcheck_adapter_{abs(hash(str(path)))}"
            module = sys.modules.get(mod_name)
            if module is None:
                loader_spec = importlib.util.spec_from_file_location(mod_name, path)
                if loader_spec is None or loader_spec.loader is None:  # not a file Python can import
                    raise AdapterError(f"could not import adapter module '{target}': not a Python source file")
                module = importlib.util.module_from_spec(loader_spec)
                sys.modules[mod_name] = module
                try:
                    loader_spec.loader.exec_module(module)
                except BaseException:
                    del sys.modules[mod_name]  # a half-run module must not be found by the next load
                    raise
        else:
            module = _import_module(target)
    except (BsdfcheckError, KeyboardInterrupt):
        raise
    except BaseException as exc:  # noqa: BLE001 - an import failure of user code (sys.exit too) is an adapter error
        raise AdapterError(f"could not import adapter module '{target}' of adapter '{spec}': "
                           f"it {describe_exit(exc, 'the module body')}") from exc
    cls = getattr(module, cls_name, None)
    if cls is None:
        raise AdapterError(f"adapter module '{target}' has no attribute '{cls_name}'")
    return cls


def load_adapter(spec: str, material: dict[str, Any], device: str | int | None = None) -> CheckedAdapter:
    """Construct the adapter named by ``spec`` for ``material``, wrapped in :class:`CheckedAdapter`.

    ``device`` (``--device``) goes to the adapters that run OpenCL kernels (:data:`DEVICE_SCHEMES`);
    the others ignore it.

    Raises
    ------
    BadInputError
        The spec or the material is invalid (exit code 2).
    AdapterError
        The adapter could not be imported or constructed (exit code 3).
    """
    try:
        convention = resolve_convention(material)
    except MaterialError as exc:
        raise BadInputError(exc.parameter, exc.value, exc.allowed) from None
    scheme, _, arg = spec.partition(":")
    path_schemes = ("exec", "lib", "file")  # their argument is a path, which may end in .py
    tracked = TrackedMaterial(material)
    if scheme in SCHEMES and (scheme in path_schemes or not spec.endswith(".py")) and not (arg and ("/" in scheme)):
        factory = SCHEMES[scheme]
        exempt = READ_BY_HARNESS + SCHEME_READ.get(scheme, ())
        try:
            kw = {"device": device} if scheme in DEVICE_SCHEMES and device is not None else {}
            return CheckedAdapter(wrap_for_convention(factory(arg, tracked, **kw), convention), spec, tracked, exempt)
        except MaterialError as exc:
            raise BadInputError(exc.parameter, exc.value, exc.allowed) from None
        except (BsdfcheckError, KeyboardInterrupt):
            raise
        except BaseException as exc:  # noqa: BLE001 - e.g. a renderer module that exits when imported
            raise AdapterError(f"adapter '{spec}' {describe_exit(exc, '__init__()')}") from exc
    cls = load_class(spec)
    try:
        inner = cls(tracked)
    except MaterialError as exc:
        raise BadInputError(exc.parameter, exc.value, exc.allowed) from None
    except (BsdfcheckError, KeyboardInterrupt):
        raise
    except BaseException as exc:  # noqa: BLE001 - any exit from the constructor (sys.exit too) is its error
        raise AdapterError(f"adapter '{spec}' failed to construct: it {describe_exit(exc, '__init__()')}") from exc
    return CheckedAdapter(wrap_for_convention(inner, convention), spec, tracked, READ_BY_HARNESS)
