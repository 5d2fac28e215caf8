"""The adapter side of a renderer convention: a wrapper that speaks the harness's frame and values.

The loader wraps the adapter object (a Python class, ``lib:``, ``exec:``, ``mitsuba``, ``file:``)
in :class:`ConventionAdapter` when the material's convention has an adapter-side knob, *before*
:class:`~bsdfcheck.adapters.protocol.CheckedAdapter` wraps it (docs/adapters.md, "Renderer
conventions"; docs/math.md section 1):

- ``frame = y-up``: the adapter's vectors are ``(tangent u, normal, tangent v)``, i.e. the
  harness's ``(x, y, z)`` is the adapter's ``(x, z, y)``. ``wi`` and ``wo`` are converted on the way
  in (``sample``, ``pdf``, ``eval``, ``delta_probability``) and the sampled ``wo`` on the way out.
  The swap is its own inverse and keeps solid angle, so ``pdf`` and ``weight`` are unchanged.
- ``eval_includes_cosine = true``: the adapter's ``eval`` returns ``f |cos theta_o|``; the wrapper
  returns ``eval / |cos theta_o|`` (0 where both are 0). ``sample``'s ``weight`` is
  ``f |cos theta_o| / pdf`` in every convention (it is what a path tracer multiplies by), so it
  passes unchanged.

Every other attribute is forwarded to the adapter (``__getattr__``): the optional protocol
declarations (``sample_dimension``, ``channels``, ``delta_only``, ``transmits``, ``two_sided``,
``ior``, ``adjoint``, ``precision``, ...) keep working. Fast paths that take or return directions
in the adapter's own frame are hidden under ``frame = y-up`` (:data:`FRAME_BOUND`): the
``histogram`` fast path bins in the harness's cells (``integrate_regions`` and
``weak_furnace_regions`` integrate over them), ``diff_grid`` returns stored directions, and a
``dist`` / ``bsdf`` object would be evaluated on harness vectors by the furnace; the checks then
take their generic paths.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from bsdfcheck.reference_impl.renderer_conventions import Convention

__all__ = ["FRAME_BOUND", "ConventionAdapter", "swap_yz", "wrap_for_convention"]

#: Optional attributes that speak the adapter's own frame: hidden when the frame is not z-up.
FRAME_BOUND = ("histogram", "integrate_regions", "weak_furnace_regions", "diff_grid", "dist", "bsdf")
#: Optional methods that take ``wi`` and are converted rather than hidden.
_WI_METHODS = ("delta_probability",)


def swap_yz(v: Any) -> Any:
    """Harness ``(x, y, z)`` <-> y-up adapter ``(x, z, y)`` (its own inverse); anything that is not
    an ``(..., 3)`` array passes unchanged, for the protocol check to report."""
    arr = np.asarray(v)
    if arr.ndim == 0 or arr.shape[-1] != 3 or not np.issubdtype(arr.dtype, np.number):
        return v
    return arr[..., [0, 2, 1]]


class ConventionAdapter:
    """Presents an adapter written for ``convention`` in the harness's convention.

    Parameters
    ----------
    adapter : object
        The adapter object (not yet wrapped in CheckedAdapter).
    convention : Convention
        The material's resolved knobs (:func:`~bsdfcheck.reference_impl.renderer_conventions.resolve_convention`).
    """

    def __init__(self, adapter: Any, convention: Convention):
        self._wrapped = adapter
        self._convention = convention
        self._y_up = convention.frame == "y-up"

    @property
    def wrapped(self) -> Any:
        """The adapter under the conversion."""
        return self._wrapped

    @property
    def convention(self) -> Convention:
        """The knobs this wrapper applies."""
        return self._convention

    def _in(self, v: np.ndarray) -> Any:
        return swap_yz(v) if self._y_up else v

    def sample(self, wi: np.ndarray, u: np.ndarray):
        """The adapter's ``sample`` at ``wi`` in its frame; ``wo`` back in the harness's frame.

        A fourth (delta) array and any ``u`` dimension pass through; ``pdf`` and ``weight`` are
        unchanged (module docstring).
        """
        out = self._wrapped.sample(self._in(wi), u)
        if not self._y_up or not isinstance(out, (tuple, list)) or len(out) < 1:
            return out
        return (swap_yz(out[0]), *out[1:])

    def pdf(self, wi: np.ndarray, wo: np.ndarray):
        """The adapter's ``pdf`` (unchanged by either knob)."""
        return self._wrapped.pdf(self._in(wi), self._in(wo))

    def eval(self, wi: np.ndarray, wo: np.ndarray):
        """The adapter's ``eval``, divided by ``|cos theta_o|`` when it includes the cosine."""
        f = self._wrapped.eval(self._in(wi), self._in(wo))
        if not self._convention.eval_includes_cosine:
            return f
        arr = np.asarray(f, dtype=np.float64)
        cos_o = np.abs(np.asarray(wo, dtype=np.float64)[..., 2])
        if arr.ndim == cos_o.ndim + 1:  # (N, C): every channel has the same cosine
            cos_o = cos_o[..., None]
        elif arr.shape != cos_o.shape:
            return f  # a shape the protocol check reports
        # f = (f |cos theta_o|) / |cos theta_o| (docs/math.md section 1); 0/0 at the horizon is 0.
        with np.errstate(divide="ignore", invalid="ignore"):
            out = arr / cos_o
        return np.where((cos_o == 0.0) & (arr == 0.0), 0.0, out)

    def __getattr__(self, name: str) -> Any:
        if name.startswith("__") or name in ("_wrapped", "_convention", "_y_up"):
            raise AttributeError(name)
        if self._y_up and name in FRAME_BOUND:
            raise AttributeError(f"{name} is in the adapter's y-up frame (hidden by the convention wrapper)")
        value = getattr(self._wrapped, name)
        if self._y_up and name in _WI_METHODS and callable(value):
            return lambda wi, *args, **kw: value(swap_yz(wi), *args, **kw)
        return value

    def __repr__(self) -> str:
        return f"ConventionAdapter({self._wrapped!r}, {self._convention.name})"


def wrap_for_convention(adapter: Any, convention: Convention) -> Any:
    """``adapter`` wrapped in :class:`ConventionAdapter` when ``convention`` has an adapter-side
    knob (a y-up frame, or ``eval`` with the cosine), else ``adapter`` itself."""
    return ConventionAdapter(adapter, convention) if convention.adapter_side else adapter
