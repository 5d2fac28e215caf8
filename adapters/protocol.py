"""The adapter protocol every BSDF under test speaks, and a wrapper that enforces it.

An adapter is a class constructed as ``Cls(material: dict)`` with three vectorized methods on
float64 numpy arrays in the local frame (z = normal, x = the ``alpha_u`` / ``exponent_u`` axis):

- ``sample(wi (N,3), u (N,D)) -> (wo (N,3), pdf (N,), weight (N,)[, delta (N,)])`` with
  ``weight = f |cos_o| / pdf``; ``pdf == 0`` or ``weight == 0`` marks a failed sample;
- ``pdf(wi (N,3), wo (N,3)) -> (N,)``: solid-angle pdf of ``wo``;
- ``eval(wi (N,3), wo (N,3)) -> (N,)``: the BSDF value ``f`` without the cosine.

Optional declarations (all default to the behaviour of an adapter that declares nothing;
:class:`CheckedAdapter` reads and validates them, and the checks ask the :class:`CheckedAdapter` only):

- ``sample_dimension`` (class or instance attribute): ``2`` (default) or ``3``, the ``D`` of ``u``.
  With 3, ``u[:,0]`` is the lobe-selection number (pbrt's ``uc``, Mitsuba's ``sample1``) and
  ``u[:,1:3]`` the 2D sample (Mitsuba's ``sample2``).
- a fourth array ``delta`` from ``sample`` (bool, or 0/1): True where ``wo`` came from a delta
  (specular) component; there ``pdf`` is the discrete probability of having chosen it
  (informational, may be 0) and ``weight`` its throughput. :meth:`CheckedAdapter.sample` gives the
  smooth view (delta samples become failed samples, ``pdf = weight = 0``),
  :meth:`CheckedAdapter.sample_full` a :class:`SampleBatch` with the delta samples.
- ``delta_probability(wi (N,3)) -> (N,)``: the probability that ``sample`` picks a delta component;
  ``delta_only`` (bool): every sample is a delta sample (a smooth conductor or dielectric).
- ``eval`` and ``sample``'s ``weight`` may be ``(N, C)`` (RGB, spectral; the same ``C``); ``pdf`` is
  always ``(N,)``; ``(N, 1)`` counts as ``(N,)``. ``channels`` (int) declares ``C``, else it is
  detected from the output.
- ``transmits`` / ``two_sided`` (bool): the BSDF has a transmission component / is two-sided.
- ``ior = (ext_ior, int_ior)``: the indices of refraction of the ``+z`` and the ``-z`` side (the
  material keys ``ext_ior``, ``int_ior`` or ``eta = int_ior / ext_ior`` take precedence; default 1).
- ``adjoint`` (bool; the material key takes precedence): ``eval`` is the adjoint BSDF
  (importance transport).

Optional fast paths an adapter may offer (the harness uses them when present):

- ``histogram(wi (3,), n, seed, domain) -> counts (n_cells + 1,)``: sample and bin in one go,
  the last entry counting failed samples. A ``histogram`` that also takes a ``progress`` argument
  (``histogram(wi, n, seed, domain, progress=None)``) gets a callable, ``progress(m)``, to call with
  the samples done since its last call, so that the progress bar advances within a long check; the
  harness reports itself what it did not (all ``n`` at the end without the argument).

The material reaches the adapter as a :class:`TrackedMaterial`: a ``dict`` that records which keys
the adapter looked at, so that :class:`CheckedAdapter` can report the keys it never read
(``unused_material_keys`` in each result; docs/plans.md, "Material keys").
"""

from __future__ import annotations

import copy
import inspect
from collections.abc import Callable, Collection, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from bsdfcheck.errors import AdapterError, BadInputError
from bsdfcheck.reference_impl.params import MaterialError, closest, known_material_keys, parse_flag


def describe_exit(exc: BaseException, call: str) -> str:
    """How adapter code left ``call``: ``called sys.exit(0) in sample()``, ``raised in sample(): ValueError: ...``.

    Used for every call into adapter code (import, construction, each method): a ``SystemExit``
    or any other ``BaseException`` other than ``KeyboardInterrupt`` there is the adapter's error.
    """
    if isinstance(exc, SystemExit):
        return f"called sys.exit({exc.code!r}) in {call}"
    return f"raised in {call}: {type(exc).__name__}: {exc}"


def takes_progress(fn: Any) -> bool:
    """Whether the callable ``fn`` (an adapter's ``histogram``) takes a ``progress`` keyword argument
    (a parameter of that name, or ``**kwargs``); False where Python cannot tell its signature."""
    try:
        params = inspect.signature(fn).parameters.values()
    except (TypeError, ValueError):
        return False
    return any((p.name == "progress" and p.kind is not p.POSITIONAL_ONLY) or p.kind is p.VAR_KEYWORD for p in params)


@runtime_checkable
class BSDFAdapter(Protocol):
    """Structural type of an adapter (see the module docstring)."""

    def sample(self, wi: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, ...]: ...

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


def _as_values(value: Any, n: int, what: str, name: str) -> np.ndarray:
    """``(N,)`` or ``(N, C)`` float values (``(N, 1)`` is returned as ``(N,)``)."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise AdapterError(f"adapter '{name}': {what} is not a float array ({exc})") from None
    if arr.ndim == 2 and arr.shape[0] == n and arr.shape[1] >= 1:
        return arr[:, 0] if arr.shape[1] == 1 else arr
    if arr.shape != (n,):
        raise AdapterError(f"adapter '{name}': {what} has shape {arr.shape}, expected ({n},) or ({n}, C)")
    return arr


def _as_delta(value: Any, n: int, name: str) -> np.ndarray:
    """The ``delta`` array of ``sample``: ``(N,)`` bool, or numbers that are all 0 or 1."""
    arr = np.asarray(value)
    if arr.shape == (n, 1):
        arr = arr[:, 0]
    if arr.shape != (n,):
        raise AdapterError(f"adapter '{name}': sample() delta has shape {arr.shape}, expected ({n},)")
    if arr.dtype == np.bool_:
        return arr
    try:
        num = arr.astype(np.float64)
    except (TypeError, ValueError) as exc:
        raise AdapterError(f"adapter '{name}': sample() delta is not a bool array ({exc})") from None
    if not np.all((num == 0.0) | (num == 1.0)):
        raise AdapterError(f"adapter '{name}': sample() delta must be bool or 0/1")
    return num == 1.0


def _flag(value: Any, what: str) -> bool:
    """A boolean declaration or material value (:func:`~bsdfcheck.reference_impl.params.parse_flag`),
    refused as bad input (exit 2)."""
    try:
        return parse_flag(bool(value) if isinstance(value, np.bool_) else value, what)
    except MaterialError as exc:
        raise BadInputError(exc.parameter, exc.value, exc.allowed) from None


def _is_number(value: Any) -> bool:
    """Whether a material value reads as a number (``1.5``, ``"1.5"``; not ``"bk7"``)."""
    try:
        float(value)
    except (TypeError, ValueError):
        return False
    return True


def _positive(value: Any, what: str) -> float:
    """A material value that must be a finite number > 0 (an index of refraction)."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise BadInputError(what, value, "a finite number > 0") from None
    if not (np.isfinite(x) and x > 0.0):
        raise BadInputError(what, value, "a finite number > 0")
    return x


@dataclass(frozen=True)
class SampleBatch:
    """Everything ``sample`` returned, delta samples included (:meth:`CheckedAdapter.sample_full`).

    Attributes
    ----------
    wo : (N, 3) array
        Sampled directions.
    pdf : (N,) array
        Solid-angle pdf of smooth samples; for delta samples the discrete probability of the
        component (informational, may be 0).
    weight : (N,) or (N, C) array
        ``f |cos_o| / pdf`` of smooth samples, the throughput of delta samples.
    delta : (N,) bool array
        True where ``wo`` came from a delta component (all False for an adapter without them).
    """

    wo: np.ndarray
    pdf: np.ndarray
    weight: np.ndarray
    delta: np.ndarray

    def smooth(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(wo, pdf, weight)`` with the delta samples turned into failed samples (pdf = weight = 0)."""
        if not np.any(self.delta):
            return self.wo, self.pdf, self.weight
        pdf = np.where(self.delta, 0.0, self.pdf)
        mask = self.delta if self.weight.ndim == 1 else self.delta[:, None]
        return self.wo, pdf, np.where(mask, 0.0, self.weight)


#: Material keys the harness reads itself through :class:`CheckedAdapter` (indices of refraction,
#: transport mode): they count as read whatever the adapter does.
PROTOCOL_KEYS = ("ext_ior", "int_ior", "eta", "adjoint")
#: Samples of the probe behind :meth:`CheckedAdapter.is_delta_only` (fixed seed: deterministic).
DELTA_PROBE_SAMPLES = 1024
DELTA_PROBE_SEED = 0x5EED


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
    the harness reads itself; :data:`PROTOCOL_KEYS` always).

    The optional declarations of the module docstring are read here: :attr:`sample_dimension`,
    :attr:`channels` and :meth:`channel`, :meth:`sample_full`, :meth:`is_delta_only`,
    :meth:`delta_probability`, :meth:`ior`, :attr:`adjoint`, :attr:`transmits`, :attr:`two_sided`.

    Raises
    ------
    AdapterError
        A missing protocol method, a ``sample_dimension`` other than 2 or 3, or a ``channels``
        that is not an integer >= 1.
    """

    def __init__(self, inner: Any, name: str, material: TrackedMaterial | None = None,
                 exempt: Collection[str] = ()):
        self.inner = inner
        self.name = name
        self.material = material
        self.exempt = tuple(exempt) + tuple(k for k in PROTOCOL_KEYS if k not in exempt)
        for method in ("sample", "pdf", "eval"):
            if not callable(getattr(inner, method, None)):
                raise AdapterError(f"adapter '{name}' has no method '{method}' (see adapters/protocol.py)")
        #: ``D`` of the ``u (N, D)`` that ``sample`` gets: 2 (default) or 3 (``u[:,0]`` selects the lobe).
        self.sample_dimension = self._sample_dimension()
        declared = getattr(inner, "channels", None)
        if declared is not None and (isinstance(declared, bool) or not isinstance(declared, (int, np.integer))
                                     or declared < 1):
            raise AdapterError(f"adapter '{name}': channels = {declared!r}; allowed: an integer >= 1")
        # The channel count: declared, or learnt from the first eval / sample output (None: not yet).
        self._channels: int | None = None if declared is None else int(declared)
        #: The channel this object shows (:meth:`channel`); None: all of them.
        self.channel_index: int | None = None
        self._delta_only_memo: dict[tuple[float, ...], bool] = {}

    def _sample_dimension(self) -> int:
        value = getattr(self.inner, "sample_dimension", 2)
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or int(value) not in (2, 3):
            raise AdapterError(f"adapter '{self.name}': sample_dimension = {value!r}; allowed: 2 | 3")
        return int(value)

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
        return self._call_kw(method, args, {})

    def _call_kw(self, method: str, args: tuple, kwargs: dict[str, Any]):
        try:
            return getattr(self.inner, method)(*args, **kwargs)
        except (AdapterError, KeyboardInterrupt):
            raise
        except BaseException as exc:  # noqa: BLE001 - any exit from the adapter (SystemExit too) is its error
            raise AdapterError(f"adapter '{self.name}' {describe_exit(exc, method + '()')}") from exc

    # --- channels --------------------------------------------------------------------------------
    def _channels_seen(self, values: np.ndarray, what: str) -> np.ndarray:
        """Check ``values`` against the channel count (and learn it from the first output)."""
        c = 1 if values.ndim == 1 else values.shape[1]
        if self._channels is None:
            self._channels = c
        elif c != self._channels:
            raise AdapterError(f"adapter '{self.name}': {what} has {c} channel(s), expected {self._channels} "
                               f"(eval and sample's weight share one channel count)")
        return values

    def _show(self, values: np.ndarray) -> np.ndarray:
        """The channel this view shows (every channel when :attr:`channel_index` is None)."""
        if self.channel_index is None or values.ndim == 1:
            return values
        return values[:, self.channel_index]

    @property
    def channels(self) -> int:
        """``C`` of the ``(N, C)`` eval and weight, 1 for scalar ones: declared, else seen in an
        output so far, else learnt from one ``eval`` of two direction pairs."""
        return self.channels_at(np.array([0.6, 0.0, 0.8]))

    def channels_at(self, wi: np.ndarray) -> int:
        """:attr:`channels`, learnt (when neither declared nor seen yet) from one ``eval`` at ``wi``:
        the pairs ``(wi, mirror of wi)`` and ``(wi, normal)``, so that an adapter that knows only
        some incident directions (a sample file) is asked about one it knows."""
        if self._channels is None:
            w = np.asarray(wi, dtype=np.float64).reshape(3)
            pairs_wi = np.array([w, w])
            pairs_wo = np.array([[-w[0], -w[1], w[2]], [0.0, 0.0, 1.0 if w[2] >= 0.0 else -1.0]])
            self._eval_all(pairs_wi, pairs_wo)
        return 1 if self._channels is None else self._channels

    def channel(self, c: int) -> CheckedAdapter:
        """A view of channel ``c``: the same adapter, with scalar ``eval`` and ``weight`` of that channel.

        Channel-dependent checks run once per channel through it (docs/checks.md, "Channels").
        The view shares the wrapped adapter, its material and the memos.
        """
        n = self.channels
        if not 0 <= int(c) < n:
            raise ValueError(f"channel {c} outside 0..{n - 1}")
        view = copy.copy(self)
        view.channel_index = int(c)
        return view

    # --- the protocol calls ----------------------------------------------------------------------
    def sample_full(self, wi: np.ndarray, u: np.ndarray) -> SampleBatch:
        """Call ``sample`` and validate everything it returned, delta samples included.

        ``u`` has :attr:`sample_dimension` columns (the harness draws that many).
        """
        n = len(wi)
        out = self._call("sample", wi, u)
        if not isinstance(out, (tuple, list)) or len(out) not in (3, 4):
            raise AdapterError(f"adapter '{self.name}': sample() must return (wo, pdf, weight) or "
                               f"(wo, pdf, weight, delta)")
        wo = _as_array(out[0], (n, 3), "sample() wo", self.name)
        pdf = _as_array(out[1], (n,), "sample() pdf", self.name)
        weight = self._channels_seen(_as_values(out[2], n, "sample() weight", self.name), "sample() weight")
        delta = _as_delta(out[3], n, self.name) if len(out) == 4 else np.zeros(n, dtype=bool)
        return SampleBatch(wo, pdf, self._show(weight), delta)

    def sample(self, wi: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Call ``sample`` and validate the result: the smooth view ``(wo, pdf, weight)``.

        Delta samples (the optional fourth array) come back as failed samples (``pdf = weight = 0``),
        so that chi2's absorbed cell tests the delta fraction too; :meth:`sample_full` keeps them.
        """
        return self.sample_full(wi, u).smooth()

    def pdf(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """Call ``pdf`` and validate the result."""
        return _as_array(self._call("pdf", wi, wo), (len(wi),), "pdf()", self.name)

    def _eval_all(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        return self._channels_seen(_as_values(self._call("eval", wi, wo), len(wi), "eval()", self.name), "eval()")

    def eval(self, wi: np.ndarray, wo: np.ndarray) -> np.ndarray:
        """Call ``eval`` and validate the result: ``(N,)``, or ``(N, C)`` for a multi-channel adapter
        seen whole (a :meth:`channel` view gives ``(N,)``)."""
        return self._show(self._eval_all(wi, wo))

    # --- delta components ------------------------------------------------------------------------
    def delta_probability(self, wi: np.ndarray) -> np.ndarray:
        """Call the optional ``delta_probability`` and validate it (``(N,)``); ask :meth:`has` first."""
        return _as_array(self._call("delta_probability", wi), (len(wi),), "delta_probability()", self.name)

    def is_delta_only(self, wi: np.ndarray) -> bool:
        """Whether every direction ``sample`` draws at ``wi`` (3,) is a delta sample.

        From the attribute ``delta_only`` when declared, else from a deterministic probe of
        :data:`DELTA_PROBE_SAMPLES` samples (memoised per ``wi``). An adapter error in the probe
        answers False (not memoised): the check that follows meets the error itself and reports it.
        """
        declared = getattr(self.inner, "delta_only", None)
        if declared is not None and not callable(declared):
            return self._declared_flag("delta_only")
        key = tuple(float(x) for x in np.asarray(wi, dtype=np.float64).ravel())
        if key not in self._delta_only_memo:
            u = np.random.default_rng(DELTA_PROBE_SEED).random((DELTA_PROBE_SAMPLES, self.sample_dimension))
            w = np.broadcast_to(np.asarray(key), (DELTA_PROBE_SAMPLES, 3)).copy()
            try:
                batch = self.sample_full(w, u)
            except AdapterError:
                return False
            self._delta_only_memo[key] = bool(np.all(batch.delta))
        return self._delta_only_memo[key]

    # --- declarations ----------------------------------------------------------------------------
    def _material_value(self, key: str) -> Any:
        """A material value the harness reads itself (not counted as a read of the adapter's)."""
        return None if self.material is None else dict.get(self.material, key)

    def ior(self) -> tuple[float, float]:
        """``(ext_ior, int_ior)``: the indices of refraction of the ``+z`` and of the ``-z`` side.

        From the material keys ``ext_ior`` (default 1) and ``int_ior`` or ``eta = int_ior / ext_ior``
        (default 1) when any of them is given, else from the adapter's ``ior`` attribute (a pair, or
        a method returning one), else ``(1, 1)``. A named IOR among the keys (Mitsuba's
        ``int_ior=bk7``) defers to the adapter's ``ior`` when it declares one.
        ``eta(w) = ext_ior if w_z > 0 else int_ior``.

        Raises
        ------
        BadInputError
            A material value that is not a finite number > 0, or ``int_ior`` and ``eta`` that disagree.
        AdapterError
            An ``ior`` attribute that is not a pair of finite numbers > 0.
        """
        ext, int_, eta = (self._material_value(k) for k in ("ext_ior", "int_ior", "eta"))
        declared = getattr(self.inner, "ior", None)
        named = any(v is not None and not _is_number(v) for v in (ext, int_, eta))
        if (ext is None and int_ is None and eta is None) or (named and declared is not None):
            # a named IOR (Mitsuba's int_ior = "bk7") is the adapter's to resolve: its declared ior
            if declared is None:
                return 1.0, 1.0
            try:
                pair = self._call("ior") if callable(declared) else declared
                e, i = (float(x) for x in pair)
            except (TypeError, ValueError) as exc:
                raise AdapterError(f"adapter '{self.name}': ior = {declared!r} is not (ext_ior, int_ior) "
                                   f"({exc})") from None
            if not all(np.isfinite(x) and x > 0.0 for x in (e, i)):
                raise AdapterError(f"adapter '{self.name}': ior = {declared!r}; allowed: two finite numbers > 0")
            return e, i
        e = 1.0 if ext is None else _positive(ext, "ext_ior")
        if int_ is not None:
            i = _positive(int_, "int_ior")
            if eta is not None and not np.isclose(_positive(eta, "eta"), i / e, rtol=1e-9, atol=0.0):
                raise BadInputError("eta", eta, f"int_ior / ext_ior = {i / e:g} (or leave one of them out)")
            return e, i
        return e, (1.0 if eta is None else _positive(eta, "eta") * e)

    @property
    def adjoint(self) -> bool:
        """Whether ``eval`` is the adjoint BSDF (importance transport): the material key ``adjoint``
        when given, else the adapter's ``adjoint`` attribute, else False."""
        value = self._material_value("adjoint")
        if value is not None:
            return _flag(value, "adjoint")
        return self._declared_flag("adjoint")

    @property
    def transmits(self) -> bool:
        """Whether the adapter declares a transmission component (attribute ``transmits``)."""
        return self._declared_flag("transmits")

    @property
    def two_sided(self) -> bool:
        """Whether the adapter declares a two-sided BSDF (attribute ``two_sided``)."""
        return self._declared_flag("two_sided")

    @property
    def fresh_outputs(self) -> bool:
        """Whether the adapter declares that ``sample``, ``pdf`` and ``eval`` return new arrays on each call,
        which it never writes to again and which share no memory with its inputs (attribute
        ``fresh_outputs``): then the batch checks reduce a batch while the adapter works on the next one
        (``checks.common.run_batches``; docs/adapters.md)."""
        return self._declared_flag("fresh_outputs")

    def _declared_flag(self, attr: str) -> bool:
        """A boolean attribute of the adapter (absent: False)."""
        value = getattr(self.inner, attr, None)
        if value is None or callable(value):
            return False
        try:
            return _flag(value, attr)
        except BadInputError:
            raise AdapterError(f"adapter '{self.name}': {attr} = {value!r}; allowed: True | False") from None

    def has(self, method: str) -> bool:
        """Whether the wrapped adapter offers an optional fast path."""
        return callable(getattr(self.inner, method, None))

    def histogram(self, wi: np.ndarray, n: int, seed: int, domain,
                  progress: Callable[[int], None] | None = None) -> np.ndarray:
        """Call the optional ``histogram`` fast path and validate its result.

        ``progress(m)`` is told of the samples as they are done: the adapter's own reports where its
        ``histogram`` takes a ``progress`` argument (:func:`takes_progress`; each capped so that the
        reports never pass ``n``), and the rest once the counts are back. The calls add up to ``n``.
        """
        told = 0
        if progress is None or not takes_progress(self.inner.histogram):
            out = self._call("histogram", wi, n, seed, domain)
        else:
            sink = progress

            def report(m: Any) -> None:
                nonlocal told
                step = min(int(m), n - told)
                if step > 0:
                    told += step
                    sink(step)

            out = self._call_kw("histogram", (wi, n, seed, domain), {"progress": report})
        counts = np.asarray(out)
        if counts.shape != (domain.n_cells + 1,):
            raise AdapterError(f"adapter '{self.name}': histogram() has shape {counts.shape}")
        if int(counts.sum()) != n:
            raise AdapterError(f"adapter '{self.name}': histogram() counts sum to {int(counts.sum())}, expected {n}")
        if progress is not None and told < n:
            progress(n - told)
        return counts.astype(np.int64)
