"""The adapter protocol every BSDF under test speaks, and a wrapper that enforces it.

An adapter is a class constructed as ``Cls(material: dict)`` with three vectorized methods on
float64 numpy arrays in the local frame (z = normal, x = the ``alpha_u`` / ``exponent_u`` axis):

- ``sample(wi (N,3), u (N,2)) -> (wo (N,3), pdf (N,), weight (N,))`` with
  ``weight = f |cos_o| / pdf``; ``pdf == 0`` or ``weight == 0`` marks a failed sample;
- ``pdf(wi (N,3), wo (N,3)) -> (N,)``: solid-angle pdf of ``wo``;
- ``eval(wi (N,3), wo (N,3)) -> (N,)``: the BSDF value ``f`` without the cosine.

Optional fast paths an adapter may offer (the harness uses them when present):

- ``histogram(wi (3,), n, seed, domain) -> counts (n_cells + 1,)``: sample and bin in one go,
  the last entry counting failed samples.

The material reaches the adapter as a :class:`TrackedMaterial`: a ``dict`` that records which keys
the adapter looked at, so that :class:`CheckedAdapter` can report the keys it never read
(``unused_material_keys`` in each result; docs/plans.md, "Material keys").
"""

from __future__ import annotations

from collections.abc import Collection, Iterable, Iterator
from typing import Any, Protocol, runtime_checkable

import numpy as np

from bsdfcheck.errors import AdapterError
from bsdfcheck.reference_impl.params import closest, known_material_keys


def describe_exit(exc: BaseException, call: str) -> str:
    """How adapter code left ``call``: ``called sys.exit(0) in sample()``, ``raised in sample(): ValueError: ...``.

    Used for every call into adapter code (import, construction, each method): a ``SystemExit``
    or any other ``BaseException`` other than ``KeyboardInterrupt`` there is the adapter's error.
    """
    if isinstance(exc, SystemExit):
        return f"called sys.exit({exc.code!r}) in {call}"
    return f"raised in {call}: {type(exc).__name__}: {exc}"


@runtime_checkable
class BSDFAdapter(Protocol):
    """Structural type of an adapter (see the module docstring)."""

    def sample(self, wi: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]: ...

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray: ...

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray: ...


def _as_array(value: Any, shape: tuple[int, ...], what: str, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise AdapterError(f"adapter '{name}': {what} is not a float array ({exc})") from None
    if arr.shape != shape:
        if arr.ndim == len(shape) + 1 and arr.shape[:-1] == shape and arr.shape[-1] == 1:
            arr = arr[..., 0]  # (N, 1) for (N,) is accepted
        else:
            raise AdapterError(f"adapter '{name}': {what} has shape {arr.shape}, expected {shape}")
    return arr


class TrackedMaterial(dict):
    """A material dict that records which keys its reader asked for.

    ``m[key]``, ``m.get(key)``, ``key in m``, ``m.pop(key)`` and ``m.setdefault(key)`` mark ``key``
    as read (present or not: :attr:`asked` also holds the keys the reader looked for and did not
    find, the best candidates for "did you mean"). Whatever hands out every key at once (iteration,
    ``keys()``, ``items()``, ``values()``, ``copy()``, ``dict(m)``, ``{**m}``, ``m | other``,
    ``json.dumps(m)``, ``copy.copy(m)``) marks the whole material as read: the reader then holds
    every key, and bsdfcheck cannot tell which it used.
    """

    def __init__(self, material: dict[str, Any]):
        super().__init__(material)
        #: The keys the material had when it was handed over (later insertions are the reader's own).
        self.given: tuple[str, ...] = tuple(dict.keys(self))
        #: Every key the reader asked for.
        self.asked: set[Any] = set()
        #: Whether the reader took every key at once.
        self.read_all = False

    def __getitem__(self, key: Any) -> Any:
        self.asked.add(key)
        return super().__getitem__(key)

    def get(self, key: Any, default: Any = None) -> Any:  # noqa: D102 - dict.get
        self.asked.add(key)
        return super().get(key, default)

    def __contains__(self, key: object) -> bool:
        self.asked.add(key)
        return super().__contains__(key)

    def pop(self, key: Any, *default: Any) -> Any:  # noqa: D102 - dict.pop
        self.asked.add(key)
        return super().pop(key, *default)

    def setdefault(self, key: Any, default: Any = None) -> Any:  # noqa: D102 - dict.setdefault
        self.asked.add(key)
        return super().setdefault(key, default)

    def _everything(self) -> None:
        self.read_all = True

    def __iter__(self) -> Iterator[Any]:
        self._everything()
        return super().__iter__()

    def keys(self):  # noqa: D102 - dict.keys
        self._everything()
        return super().keys()

    def items(self):  # noqa: D102 - dict.items
        self._everything()
        return super().items()

    def values(self):  # noqa: D102 - dict.values
        self._everything()
        return super().values()

    def copy(self) -> dict[str, Any]:  # noqa: D102 - dict.copy, a plain dict
        self._everything()
        return dict(super().items())

    def __or__(self, other: Any) -> Any:
        self._everything()
        return dict(super().items()) | other

    def __ror__(self, other: Any) -> Any:
        self._everything()
        return other | dict(super().items())

    def unread(self, exempt: Collection[str] = ()) -> list[str]:
        """The given keys nobody asked for, in their order (none once the whole dict was taken)."""
        if self.read_all:
            return []
        return [k for k in self.given if k not in self.asked and k not in exempt]

    def suggestion(self, key: str) -> str | None:
        """The key ``key`` was probably meant to be: one the reader looked for and did not find, or
        a key some part of bsdfcheck reads."""
        missing = [k for k in self.asked if isinstance(k, str) and k not in self.given]
        known = (k for k in known_material_keys() if k not in self.given)
        return closest(key, dict.fromkeys([*sorted(missing), *known]))


def did_you_mean(unread: Iterable[str], suggestions: dict[str, str]) -> str:
    """``"; did you mean `b`?"`` (with ``(for `a`)`` when several keys are unread), or ``""``."""
    unread = list(unread)
    if len(suggestions) == 1 and len(unread) == 1:
        return f"; did you mean `{next(iter(suggestions.values()))}`?"
    if suggestions:
        return "; did you mean " + ", ".join(f"`{v}` (for `{k}`)" for k, v in suggestions.items()) + "?"
    return ""


def unused_keys_message(adapter: str, unread: Iterable[str], suggestions: dict[str, str]) -> str:
    """``material key(s) `a` were not read by adapter X; did you mean `b`?``"""
    unread = list(unread)
    names = ", ".join(f"`{k}`" for k in unread)
    return f"material key(s) {names} were not read by adapter {adapter}" + did_you_mean(unread, suggestions)


class CheckedAdapter:
    """Wraps an adapter: converts and validates shapes, turns exceptions into AdapterError.

    Non-finite *values* are passed through: they are findings about the BSDF, which the checks
    report (a NaN pdf fails a check), not protocol errors.

    ``material`` is the :class:`TrackedMaterial` the adapter was constructed with (None: not
    tracked); ``exempt`` are keys that count as read whatever the adapter does (``model``, the keys
    the harness reads itself).
    """

    def __init__(self, inner: Any, name: str, material: TrackedMaterial | None = None,
                 exempt: Collection[str] = ()):
        self.inner = inner
        self.name = name
        self.material = material
        self.exempt = tuple(exempt)
        for method in ("sample", "pdf", "eval"):
            if not callable(getattr(inner, method, None)):
                raise AdapterError(f"adapter '{name}' has no method '{method}' (see adapters/protocol.py)")

    def unused_material_keys(self) -> list[str]:
        """The material keys the adapter has not read so far (constructor and every call)."""
        return [] if self.material is None else self.material.unread(self.exempt)

    def unused_material_hints(self) -> dict[str, str]:
        """For each unused key that resembles one, the key it was probably meant to be."""
        if self.material is None:
            return {}
        return {k: s for k in self.unused_material_keys() if (s := self.material.suggestion(k))}

    def unused_material_warning(self) -> str | None:
        """A warning naming :meth:`unused_material_keys` and their closest known keys, or None."""
        unread = self.unused_material_keys()
        if not unread:
            return None
        return unused_keys_message(self.name, unread, self.unused_material_hints())

    def _call(self, method: str, *args):
        try:
            return getattr(self.inner, method)(*args)
        except (AdapterError, KeyboardInterrupt):
            raise
        except BaseException as exc:  # noqa: BLE001 - any exit from the adapter (SystemExit too) is its error
            raise AdapterError(f"adapter '{self.name}' {describe_exit(exc, method + '()')}") from exc

    def sample(self, wi: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Call ``sample`` and validate the result."""
        n = len(wi)
        out = self._call("sample", wi, u)
        if not isinstance(out, (tuple, list)) or len(out) != 3:
            raise AdapterError(f"adapter '{self.name}': sample() must return (wo, pdf, weight)")
        wo = _as_array(out[0], (n, 3), "sample() wo", self.name)
        pdf = _as_array(out[1], (n,), "sample() pdf", self.name)
        weight = _as_array(out[2], (n,), "sample() weight", self.name)
        return wo, pdf, weight

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """Call ``pdf`` and validate the result."""
        return _as_array(self._call("pdf", wi, wo), (len(wi),), "pdf()", self.name)

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """Call ``eval`` and validate the result."""
        return _as_array(self._call("eval", wi, wo), (len(wi),), "eval()", self.name)

    def has(self, method: str) -> bool:
        """Whether the wrapped adapter offers an optional fast path."""
        return callable(getattr(self.inner, method, None))

    def histogram(self, wi: np.ndarray, n: int, seed: int, domain) -> np.ndarray:
        """Call the optional ``histogram`` fast path and validate its result."""
        out = self._call("histogram", wi, n, seed, domain)
        counts = np.asarray(out)
        if counts.shape != (domain.n_cells + 1,):
            raise AdapterError(f"adapter '{self.name}': histogram() has shape {counts.shape}")
        if int(counts.sum()) != n:
            raise AdapterError(f"adapter '{self.name}': histogram() counts sum to {int(counts.sum())}, expected {n}")
        return counts.astype(np.int64)
