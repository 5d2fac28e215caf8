"""All checks; importing this package registers them in :data:`REGISTRY`."""

from . import chi2, diff, furnace, pdf_integral, reciprocity, stability, weight  # noqa: F401
from .base import REGISTRY, CheckContext, CheckSpec, register

__all__ = ["REGISTRY", "CheckContext", "CheckSpec", "register"]
