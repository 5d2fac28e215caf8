"""A renderer's own ``adapters`` package wins over bsdfcheck's old module paths (in-process, quick).

``adapters/loader.py`` reads a pre-0.2 spec such as ``adapters.reference:ReferenceAdapter`` as
``bsdfcheck.adapters.reference`` only when no importable ``adapters`` package provides it.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from bsdfcheck.adapters.loader import load_class
from bsdfcheck.adapters.reference import ReferenceAdapter

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def fresh_adapters(monkeypatch):
    """No ``adapters`` module imported and the repository root off ``sys.path``; restored afterwards."""
    saved = {k: v for k, v in sys.modules.items() if k == "adapters" or k.startswith("adapters.")}
    for k in saved:
        monkeypatch.delitem(sys.modules, k)
    monkeypatch.setattr(sys, "path", [p for p in sys.path if p and Path(p).resolve() != ROOT])
    yield monkeypatch
    for k in [k for k in sys.modules if k == "adapters" or k.startswith("adapters.")]:
        del sys.modules[k]


def test_renderers_own_adapters_package_wins(fresh_adapters, tmp_path):
    pkg = tmp_path / "adapters"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "reference.py").write_text("class ReferenceAdapter:\n    OWN = True\n")
    (pkg / "my_bsdf.py").write_text("class MyBSDF:\n    pass\n")
    fresh_adapters.syspath_prepend(str(tmp_path))
    own = load_class("adapters.reference:ReferenceAdapter")
    assert own is not ReferenceAdapter and own.OWN
    assert load_class("adapters.my_bsdf:MyBSDF").__module__ == "adapters.my_bsdf"
    assert sys.modules["adapters"].__file__ == str(pkg / "__init__.py")


def test_old_module_path_without_an_adapters_package(fresh_adapters):
    assert load_class("adapters.reference:ReferenceAdapter") is ReferenceAdapter
