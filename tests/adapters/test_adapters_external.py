"""External adapters: the example C GGX over the process protocol and the C ABI, sample files.

The C examples are compiled here with the system compiler (scripts/setup.sh installs gcc).
"""

from __future__ import annotations

import json
import sys
import textwrap

import numpy as np
import pytest

from bsdfcheck.adapters.examples.build import build_exec, build_lib
from bsdfcheck.adapters.loader import load_adapter
from bsdfcheck.adapters.reference import ReferenceAdapter
from bsdfcheck.adapters.sample_file import SampleFileAdapter, dump_samples
from bsdfcheck.errors import AdapterError, BadInputError
from bsdfcheck.results import IncidentDirection

GGX = "ggx:alpha_u=0.2,alpha_v=0.05"
MAT = {"model": "ggx", "alpha_u": 0.2, "alpha_v": 0.05}


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    d = tmp_path_factory.mktemp("examples")
    return {
        "exec": build_exec(d),
        "exec_bug": build_exec(d, planted_bug=True),
        "lib": build_lib(d),
        "lib_bug": build_lib(d, planted_bug=True),
    }


def _check(cli, tmp_path, adapter, material=GGX, checks="chi2,diff", theta="0,45,80", samples="3e5", seed="1"):
    out = tmp_path / "r.json"
    proc = cli("check", "--adapter", adapter, "--material", material, "--wi-theta", theta, "--samples", samples,
               "--seed", seed, "--checks", checks, "--json", str(out))
    data = json.loads(out.read_text()) if out.exists() else None
    return proc, data


@pytest.mark.parametrize("kind", ["exec", "lib"])
def test_example_ggx_passes_chi2_and_diff(cli, tmp_path, built, kind):
    proc, data = _check(cli, tmp_path, f"{kind}:{built[kind]}")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert data["passed"] and len(data["results"]) == 6
    diffs = [r for r in data["results"] if r["check"] == "diff"]
    assert all(r["statistic"] < 1e-9 for r in diffs)  # same float64 model as the reference


@pytest.mark.parametrize("kind", ["exec", "lib"])
def test_example_ggx_passes_every_check_down_to_subnormal_cosines(cli, tmp_path, built, kind):
    """The example a renderer team copies holds at the extremes too: the stability check probes cos theta
    down to subnormals, where its Lambda once gave inf / inf and f overflowed (NaN weights and evals)."""
    for material in (GGX, GGX + ",shadowing=separable"):
        proc, data = _check(cli, tmp_path, f"{kind}:{built[kind]}", material=material, theta="0,80",
                            checks="weight,reciprocity,furnace,stability,pdf-integral", samples="2e5")
        assert proc.returncode == 0, proc.stdout + proc.stderr
        assert data["passed"] and len(data["results"]) == 10
        stab = [r for r in data["results"] if r["check"] == "stability"]
        assert all(not any(r["details"]["counts"].values()) for r in stab)


@pytest.mark.parametrize("kind", ["exec", "lib"])
def test_example_with_planted_bug_fails(cli, tmp_path, built, kind):
    proc, data = _check(cli, tmp_path, f"{kind}:{built[kind + '_bug']}", theta="45")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    by = {r["check"]: r for r in data["results"]}
    assert not by["chi2"]["passed"] and by["chi2"]["p_value"] < 1e-12
    assert not by["diff"]["passed"] and by["diff"]["details"]["worst_pair"]["quantity"] == "pdf"


def test_example_separable_shadowing_matches_reference(built):
    a = load_adapter(f"lib:{built['lib']}", {**MAT, "shadowing": "separable"})
    r = ReferenceAdapter({**MAT, "shadowing": "separable"})
    rng = np.random.default_rng(3)
    wi = np.tile(IncidentDirection(60, 10).vector, (1000, 1))
    wo, _, _ = r.sample(wi, rng.random((1000, 2)))
    np.testing.assert_allclose(a.eval(wi, wo), r.eval(wi, wo), rtol=1e-12, atol=0)


def test_example_rejects_materials_with_exit_2(cli, built):
    for adapter in (f"exec:{built['exec']}", f"lib:{built['lib']}"):
        proc = cli("check", "--adapter", adapter, "--material", "beckmann:alpha=0.3", "--samples", "1e3")
        assert proc.returncode == 2, proc.stderr
        assert "model" in proc.stderr and "ggx" in proc.stderr
        proc = cli("check", "--adapter", adapter, "--material", "ggx:alpha_u=nan,alpha_v=0.1", "--samples", "1e3")
        assert proc.returncode == 2 and "finite" in proc.stderr, proc.stderr


def test_missing_program_and_library_are_bad_input(tmp_path):
    with pytest.raises(BadInputError, match="no file"):
        load_adapter(f"exec:{tmp_path}/nope", MAT)
    with pytest.raises(BadInputError, match="no file"):
        load_adapter(f"lib:{tmp_path}/libnope.so", MAT)
    not_a_lib = tmp_path / "libfake.so"
    not_a_lib.write_text("junk")
    with pytest.raises(AdapterError, match="could not load"):
        load_adapter(f"lib:{not_a_lib}", MAT)


# --- misbehaving children: crash, wrong sizes, hang ------------------------------------
CHILD = textwrap.dedent('''
    import struct, sys, time
    mode = sys.argv[1]
    i, o = sys.stdin.buffer, sys.stdout.buffer
    magic, version, n = struct.unpack("<8sII", i.read(16)); i.read(n)
    msg = b"python-child"
    o.write(struct.pack("<8sIII", magic, 1, 0, len(msg)) + msg); o.flush()
    op, _, n = struct.unpack("<IIQ", i.read(16))
    i.read(n * (5 if op == 1 else 6) * 8)
    if mode == "crash":
        sys.stderr.write("segfault-like failure in the renderer: lobe table corrupt\\n"); sys.stderr.flush()
        sys.exit(139)
    if mode == "short":
        o.write(struct.pack("<IIQ", 0, op, n - 1) + b"\\0" * 8 * (n - 1)); o.flush()
    if mode == "hang":
        sys.stderr.write("child: waiting forever\\n"); sys.stderr.flush()
        time.sleep(60)
    if mode == "error":
        m = b"no lobe for this wi"
        o.write(struct.pack("<IIQ", 1, op, len(m)) + m); o.flush()
    time.sleep(5)
''')


@pytest.fixture
def child(tmp_path):
    path = tmp_path / "child.py"
    path.write_text(CHILD)

    def make(mode: str, **material):
        return load_adapter(f"exec:{sys.executable} {path} {mode}", {**MAT, **material})

    return make


def test_child_crash_reports_stderr(child):
    a = child("crash")
    wi = np.tile([0.0, 0.0, 1.0], (10, 1))
    with pytest.raises(AdapterError, match="lobe table corrupt") as exc:
        a.pdf(wi, wi)
    assert "exited with status 139" in str(exc.value)
    with pytest.raises(AdapterError, match="no longer running"):
        a.pdf(wi, wi)


def test_child_wrong_size_is_an_adapter_error(child):
    a = child("short")
    with pytest.raises(AdapterError, match="9 rows, expected 10"):
        a.eval(np.tile([0.0, 0.0, 1.0], (10, 1)), np.tile([0.0, 0.0, 1.0], (10, 1)))


def test_child_hang_times_out(child):
    a = child("hang", exec_timeout=1.0)
    with pytest.raises(AdapterError, match=r"(?s)within 1 s .*waiting forever"):
        a.sample(np.tile([0.0, 0.0, 1.0], (4, 1)), np.zeros((4, 2)))


def test_child_error_message_is_reported(child):
    a = child("error")
    with pytest.raises(AdapterError, match="no lobe for this wi"):
        a.pdf(np.tile([0.0, 0.0, 1.0], (3, 1)), np.tile([0.0, 0.0, 1.0], (3, 1)))


def test_bad_timeout_is_bad_input(child):
    with pytest.raises(BadInputError, match="exec_timeout"):
        child("error", exec_timeout=-1)


def test_crashing_child_gives_exit_3_in_the_cli(cli, tmp_path):
    path = tmp_path / "child.py"
    path.write_text(CHILD)
    proc = cli("check", "--adapter", f"exec:{sys.executable} {path} crash", "--material", GGX, "--samples", "1e3")
    assert proc.returncode == 3, proc.stdout + proc.stderr
    assert "lobe table corrupt" in proc.stdout + proc.stderr


# --- sample files ----------------------------------------------------------------------
BROAD = {"model": "ggx", "alpha_u": 0.5, "alpha_v": 0.3}
BROAD_S = "ggx:alpha_u=0.5,alpha_v=0.3"


@pytest.fixture(scope="module")
def sample_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("samples")
    wis = [IncidentDirection(30, 30).vector, IncidentDirection(70, 30).vector]
    good = dump_samples(d / "good.npz", ReferenceAdapter(BROAD), wis, 200_000, seed=5, grid=(256, 128),
                        material=BROAD)

    class Buggy(ReferenceAdapter):
        def sample(self, wi, u):  # a sampler that stretches the lobe: u2 squashed towards 1
            return super().sample(wi, np.stack([u[:, 0], u[:, 1] ** 0.8], axis=1))

    bad = dump_samples(d / "bad.npz", Buggy(BROAD), wis, 200_000, seed=5, grid=(256, 128), material=BROAD)
    return good, bad


def test_sample_file_passes_chi2_and_diff_offline(cli, tmp_path, sample_files):
    proc, data = _check(cli, tmp_path, f"file:{sample_files[0]}", material=BROAD_S, theta="30,70", samples="2e5")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert data["passed"] and {r["check"] for r in data["results"]} == {"chi2", "diff"}


def test_sample_file_from_a_buggy_sampler_fails_chi2(cli, tmp_path, sample_files):
    proc, data = _check(cli, tmp_path, f"file:{sample_files[1]}", material=BROAD_S, theta="30", checks="chi2",
                        samples="2e5")
    assert proc.returncode == 1
    assert data["results"][0]["p_value"] < 1e-12


def test_sample_file_limits_are_stated(sample_files):
    a = SampleFileAdapter(str(sample_files[0]), {})
    from bsdfcheck.domain import sphere_domain

    wi = IncidentDirection(30, 30).vector
    with pytest.raises(AdapterError, match="holds 200000 samples"):
        a.histogram(wi, 300_000, 1, sphere_domain())
    with pytest.raises(AdapterError, match="no samples for wi"):
        a.histogram(IncidentDirection(10, 0).vector, 10, 1, sphere_domain())
    with pytest.raises(AdapterError, match="cannot draw new samples"):
        a.sample(np.tile(wi, (5, 1)), np.random.default_rng(0).random((5, 2)))
    # stored (wi, u) rows replay exactly
    wo, pdf, weight = a.sample(a.wi[:3], a.u[:3])
    np.testing.assert_array_equal(wo, a.wo[:3])
    assert 0.0 < a.grid_interpolation_error() < 0.05


def test_sample_file_format_errors(tmp_path):
    bad = tmp_path / "bad.npz"
    np.savez(bad, format_version=np.int64(7), wi=np.zeros((1, 3)))
    with pytest.raises(BadInputError, match="format_version"):
        SampleFileAdapter(str(bad), {})
    np.savez(bad, format_version=np.int64(1), wi=np.zeros((2, 3)), u=np.zeros((2, 2)), wo=np.zeros((2, 3)),
             pdf=np.zeros(3), weight=np.zeros(2))
    with pytest.raises(BadInputError, match="pdf"):
        SampleFileAdapter(str(bad), {})


def test_exec_of_a_python_script_is_routed_to_the_process_adapter(tmp_path):
    script = tmp_path / "not_a_protocol_speaker.py"
    script.write_text(f"#!{sys.executable}\nimport sys\nsys.stdout.write('hello')\nsys.stderr.write('I print text')\n")
    script.chmod(0o755)
    with pytest.raises(AdapterError, match="(?s)during the handshake.*I print text"):
        load_adapter(f"exec:{script}", MAT)


def test_exec_keeps_a_symlinked_program_name(tmp_path):
    """A venv's ``bin/python`` is a symlink: the program must be started under the link's name
    (its target alone runs without the venv's packages), so the path is made absolute, not resolved."""
    real = tmp_path / "real_program.sh"
    real.write_text("#!/bin/sh\necho \"started as $0\" >&2\nexit 1\n")
    real.chmod(0o755)
    link = tmp_path / "venv_bin" / "linked_program"
    link.parent.mkdir()
    link.symlink_to(real)
    with pytest.raises(AdapterError, match="started as .*linked_program"):
        load_adapter(f"exec:{link}", MAT)
