"""The optional protocol extensions of ``lib:`` and ``exec:`` (third random number, channels, delta
flags, delta probability, transmits / two-sided / adjoint flags, iors): a C library that exports every
optional symbol of ``bsdfcheck.h`` and a Python child that declares them in its handshake. Old
libraries and programs (the GGX examples) keep the defaults: 2 random numbers, one channel, no delta.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from bsdfcheck.adapters.examples.build import HERE, build_exec, build_lib, compiler
from bsdfcheck.adapters.loader import load_adapter
from bsdfcheck.adapters.process import ProcessAdapter, parse_declarations
from bsdfcheck.errors import AdapterError

MAT = {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05}
DECLARED = ("delta_only", "transmits", "two_sided", "adjoint", "ior", "delta_probability")

# A toy BSDF exercising every optional symbol: with u[0] < 0.25 a mirror (delta) sample, else a
# diffuse one; RGB values; the values echo the random numbers so the test sees what C received.
EXT_C = textwrap.dedent(r'''
    #include "bsdfcheck.h"
    #include <math.h>
    #include <stdlib.h>
    struct bsdfcheck_state { char error[8]; };
    int bsdfcheck_abi_version(void) { return BSDFCHECK_ABI_VERSION; }
    bsdfcheck_state *bsdfcheck_init(const char *j, char *e, size_t n) { (void)j; (void)e; (void)n;
        return (bsdfcheck_state *)calloc(1, sizeof(bsdfcheck_state)); }
    void bsdfcheck_release(bsdfcheck_state *s) { free(s); }
    const char *bsdfcheck_last_error(const bsdfcheck_state *s) { (void)s; return "none"; }
    int bsdfcheck_sample_dimension(const bsdfcheck_state *s) { (void)s; return DIM; }
    int bsdfcheck_channels(const bsdfcheck_state *s) { (void)s; return 3; }
    int bsdfcheck_transmits(const bsdfcheck_state *s) { (void)s; return 0; }
    int bsdfcheck_two_sided(const bsdfcheck_state *s) { (void)s; return 7; }
    int bsdfcheck_ior(const bsdfcheck_state *s, double *e, double *i) { (void)s; *e = 1.0; *i = 1.5; return 0; }
    int bsdfcheck_delta_probability(bsdfcheck_state *s, int64_t n, const double *wi, double *p) {
        (void)s; for (int64_t k = 0; k < n; k++) p[k] = 0.25 + 0.0 * wi[3 * k]; return 0; }
    int bsdfcheck_sample_delta(bsdfcheck_state *s, int64_t n, const double *wi, const double *u,
                               double *wo, double *pdf, double *weight, uint8_t *delta) {
        (void)s;
        for (int64_t k = 0; k < n; k++) {
            const double *v = u + 3 * k;
            delta[k] = v[0] < 0.25;
            wo[3 * k] = -wi[3 * k]; wo[3 * k + 1] = -wi[3 * k + 1]; wo[3 * k + 2] = wi[3 * k + 2];
            pdf[k] = v[0];
            weight[3 * k] = v[1]; weight[3 * k + 1] = v[2]; weight[3 * k + 2] = 2.0;
        }
        return 0;
    }
    int bsdfcheck_eval(bsdfcheck_state *s, int64_t n, const double *wi, const double *wo, double *f) {
        (void)s; for (int64_t k = 0; k < n; k++) { f[3*k] = wi[3*k+2]; f[3*k+1] = wo[3*k+2]; f[3*k+2] = 1.0; }
        return 0; }
    int bsdfcheck_pdf(bsdfcheck_state *s, int64_t n, const double *wi, const double *wo, double *p) {
        (void)s; (void)wo; for (int64_t k = 0; k < n; k++) p[k] = wi[3 * k + 2]; return 0; }
''')


def _build(tmp_path, dim: int = 3):
    src = tmp_path / "ext.c"
    src.write_text(EXT_C)
    out = tmp_path / f"libext{dim}.so"
    subprocess.run([compiler(), "-std=c99", "-Wall", "-Werror", "-shared", "-fPIC", f"-DDIM={dim}", "-I", str(HERE),
                    "-o", str(out), str(src)], check=True, capture_output=True)
    return out


def _wi(n: int) -> np.ndarray:
    return np.tile([0.6, 0.0, 0.8], (n, 1))


@pytest.fixture(scope="module")
def old(tmp_path_factory):
    d = tmp_path_factory.mktemp("old")
    return build_lib(d), build_exec(d)


def test_old_library_and_program_keep_the_defaults(old):
    for spec in (f"lib:{old[0]}", f"exec:{old[1]}"):
        a = load_adapter(spec, MAT).inner
        assert (a.sample_dimension, a.channels) == (2, 1), spec
        assert not any(hasattr(a, k) for k in DECLARED), spec
        out = a.sample(_wi(5), np.full((5, 2), 0.3))
        assert len(out) == 3 and out[2].shape == (5,)
        assert a.eval(_wi(5), out[0]).shape == (5,)


def test_library_extensions_reach_the_python_object(tmp_path):
    a = load_adapter(f"lib:{_build(tmp_path)}", {"model": "toy"}).inner
    assert (a.sample_dimension, a.channels) == (3, 3)
    assert a.transmits is False and a.two_sided is True and a.ior == (1.0, 1.5)
    assert not hasattr(a, "delta_only") and not hasattr(a, "adjoint")
    u = np.array([[0.1, 0.2, 0.3], [0.9, 0.4, 0.5], [0.25, 0.6, 0.7]])
    wo, pdf, weight, delta = a.sample(_wi(3), u)
    np.testing.assert_array_equal(pdf, u[:, 0])  # the C code saw all three columns, in order
    np.testing.assert_array_equal(weight, np.column_stack([u[:, 1], u[:, 2], [2.0] * 3]))
    assert delta.dtype == bool and delta.tolist() == [True, False, False]
    np.testing.assert_array_equal(wo, [[-0.6, 0.0, 0.8]] * 3)
    f = a.eval(_wi(3), wo)
    assert f.shape == (3, 3) and np.all(f[:, 2] == 1.0)
    assert a.pdf(_wi(3), wo).shape == (3,)
    np.testing.assert_array_equal(a.delta_probability(_wi(4)), [0.25] * 4)
    with pytest.raises(AdapterError, match=r"expected \(3, 3\)"):
        a.sample(_wi(3), u[:, :2])  # an adapter declaring 3 dimensions gets 3 columns


def test_library_with_a_bad_sample_dimension_is_an_adapter_error(tmp_path):
    with pytest.raises(AdapterError, match="bsdfcheck_sample_dimension returned 4; allowed: 2 or 3"):
        load_adapter(f"lib:{_build(tmp_path, dim=4)}", {"model": "toy"})


# --- exec: declarations in the handshake ---------------------------------------------------
CHILD = textwrap.dedent('''
    import json, struct, sys
    from array import array
    decl = sys.argv[1]
    i, o = sys.stdin.buffer, sys.stdout.buffer
    magic, version, n = struct.unpack("<8sII", i.read(16)); i.read(n)
    msg = b"ext-child" + (b"\\0" + decl.encode() if decl else b"")
    o.write(struct.pack("<8sIII", magic, 1, 0, len(msg)) + msg); o.flush()
    d = json.loads(decl) if decl else {}
    dim, c, delta = d.get("sample_dimension", 2), d.get("channels", 1), d.get("delta", False)
    while True:
        head = i.read(16)
        if len(head) < 16:
            break
        op, _, n = struct.unpack("<IIQ", head)
        if op == 0:
            break
        a = array("d", i.read(n * {1: 3 + dim, 2: 6, 3: 6, 4: 3}[op] * 8))
        wi = [a[3 * k : 3 * k + 3] for k in range(n)]
        if op == 1:
            u = [a[3 * n + dim * k : 3 * n + dim * (k + 1)] for k in range(n)]
            out = [0.0, 0.0, 1.0] * n + [v[0] for v in u] + [v[-1] for v in u for _ in range(c)]
            out += [float(v[0] < 0.5) for v in u] if delta else []
        elif op == 2:
            out = [w[2] * (j + 1) for w in wi for j in range(c)]
        elif op == 3:
            out = [w[2] for w in wi]
        else:
            out = [0.125] * n
        o.write(struct.pack("<IIQ", 0, op, n) + array("d", out).tobytes()); o.flush()
''')


@pytest.fixture
def child(tmp_path):
    path = tmp_path / "child.py"
    path.write_text(CHILD)

    def make(decl: dict | str | None):
        text = decl if isinstance(decl, str) else (json.dumps(decl) if decl is not None else "")
        return ProcessAdapter(f"{sys.executable} {path} '{text}'", {"model": "toy"})

    return make


def test_program_declarations_reach_the_python_object(child):
    a = child({"sample_dimension": 3, "channels": 3, "delta": True, "delta_probability": True, "transmits": True,
               "adjoint": False, "ior": [1.0, 1.5]})
    assert a.name == "ext-child"
    assert (a.sample_dimension, a.channels) == (3, 3)
    assert a.transmits is True and a.adjoint is False and a.ior == (1.0, 1.5)
    assert not hasattr(a, "two_sided") and not hasattr(a, "delta_only")
    u = np.array([[0.1, 0.2, 0.3], [0.7, 0.4, 0.5]])
    wo, pdf, weight, delta = a.sample(_wi(2), u)
    np.testing.assert_array_equal(pdf, u[:, 0])
    np.testing.assert_array_equal(weight, np.repeat(u[:, 2:3], 3, axis=1))
    assert delta.tolist() == [True, False]
    np.testing.assert_allclose(a.eval(_wi(2), wo), [[0.8, 1.6, 2.4]] * 2, rtol=1e-15)
    np.testing.assert_array_equal(a.delta_probability(_wi(3)), [0.125] * 3)
    with pytest.raises(AdapterError, match=r"expected \(2, 3\)"):
        a.sample(_wi(2), u[:, :2])
    a.close()


def test_program_without_declarations_is_unchanged(child):
    a = child(None)
    assert (a.sample_dimension, a.channels) == (2, 1) and not any(hasattr(a, k) for k in DECLARED)
    out = a.sample(_wi(2), np.full((2, 2), 0.25))
    assert len(out) == 3 and out[2].tolist() == [0.25, 0.25]
    a.close()


@pytest.mark.parametrize("decl, message", [
    ({"sample_dimension": 4}, "sample_dimension=4 is invalid; allowed: 2 or 3"),
    ({"channels": 0}, "channels=0 is invalid"),
    ({"ior": [1.0, -1.5]}, "ior=.* is invalid"),
    ({"delta": 1}, "delta=1 is invalid"),
    ({"sample_dimensions": 3}, "unknown declaration 'sample_dimensions'"),
    ("[3]", "must be a JSON object"),
    ("{sample_dimension: 3", "are not JSON"),
])
def test_bad_declarations_are_adapter_errors(child, decl, message):
    with pytest.raises(AdapterError, match=message):
        child(decl)


def test_parse_declarations_of_a_plain_name_is_empty():
    assert parse_declarations("example-ggx 1.0", "p") == {}
    assert parse_declarations("x\0", "p") == {}
    assert parse_declarations('x\0{"two_sided": true}', "p") == {"two_sided": True}

