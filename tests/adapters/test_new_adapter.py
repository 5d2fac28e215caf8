"""``bsdfcheck new-adapter``: every generated skeleton builds and passes every check, through the
exact command its README gives; a planted edit of the C skeleton (pdf lobe weights 0.4 / 0.6 while
the sampler chooses 0.5 / 0.5) fails chi2; the three languages implement the same BSDF; the
command refuses a non-empty DIR and an unknown language with exit 2.
"""

from __future__ import annotations

import importlib.util
import json
import shlex
import shutil
import subprocess
import sys

import numpy as np
import pytest

from bsdfcheck.adapters.clib import SharedLibraryAdapter
from bsdfcheck.adapters.loader import load_adapter
from bsdfcheck.checks import REGISTRY
from bsdfcheck.materials import parse_material_string
from bsdfcheck.new_adapter import LANGUAGES, MATERIAL, write_skeleton

CHECK_FLAGS = ("--wi-theta", "0,80", "--samples", "1e5", "--seed", "3")
PLANTED = ("P_DIFFUSE * p_diffuse + (1.0 - P_DIFFUSE) * p_ggx", "0.4 * p_diffuse + 0.6 * p_ggx")


def _material() -> dict:
    return parse_material_string(MATERIAL)


def _readme_command(directory) -> list[str]:
    """The ``bsdfcheck check ...`` line of the generated README, as argv (without ``bsdfcheck``)."""
    lines = [ln for ln in (directory / "README.md").read_text().splitlines() if ln.startswith("bsdfcheck check ")]
    assert len(lines) == 1
    return shlex.split(lines[0])[1:]


def _build(lang: str, d) -> None:
    if lang == "c":
        cmd = [["make", "-C", str(d)]]
    elif lang == "cpp":
        cmd = [["cmake", "-S", str(d), "-B", str(d / "build")], ["cmake", "--build", str(d / "build")]]
    else:
        return
    for c in cmd:
        if not shutil.which(c[0]):
            pytest.skip(f"{c[0]} is not installed (scripts/setup.sh installs it)")
        proc = subprocess.run(c, capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.fixture(scope="module")
def skeletons(tmp_path_factory):
    base = tmp_path_factory.mktemp("skeletons")
    out = {}
    for lang in LANGUAGES:
        d = base / lang
        write_skeleton(lang, d)
        _build(lang, d)
        out[lang] = d
    return out


def _harness_has_sample_dimension() -> bool:
    return hasattr(load_adapter("reference", {"model": "ggx", "alpha": 0.3}), "sample_dimension")


def _every_check_handles_three_numbers() -> bool:
    """Whether the rest of helper core's work is on this branch: reciprocity and stability draw
    ``sample_dimension`` numbers, and diff is not_applicable without a reference model. (A probe of
    the harness's source, not of the skeleton; drop it, and ``needs_all_checks``, once main has both.)"""
    import inspect

    from bsdfcheck.checks import diff, reciprocity, stability

    return (all("sample_dimension" in inspect.getsource(m) for m in (reciprocity, stability))
            and "NotApplicable" in inspect.getsource(diff))


needs_core = pytest.mark.skipif(not _harness_has_sample_dimension(),
                                reason="the harness's third-random-number support (helper core) has not landed")
needs_all_checks = pytest.mark.skipif(
    not _every_check_handles_three_numbers(),
    reason="reciprocity/stability with 3 random numbers and diff's not_applicable (helper core) have not landed")


def _run(cli, tmp_path, argv: list[str]):
    out = tmp_path / "r.json"
    proc = cli(*argv, *CHECK_FLAGS, "--json", str(out))
    return proc, (json.loads(out.read_text()) if out.exists() else None)


def _adapter_spec(argv: list[str]) -> str:
    return argv[argv.index("--adapter") + 1]


# --- the skeletons pass every check through their README's command ----------------------------
@needs_core
@pytest.mark.parametrize("lang", list(LANGUAGES))
def test_generated_skeleton_passes_the_sampling_checks(cli, tmp_path, skeletons, lang):
    argv = _readme_command(skeletons[lang])
    argv[argv.index("--checks") + 1] = "chi2,pdf-integral,weight,furnace"
    proc, data = _run(cli, tmp_path, argv)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert len(data["results"]) == 8 and all(r["status"] == "passed" for r in data["results"])


@needs_all_checks
@pytest.mark.parametrize("lang", list(LANGUAGES))
def test_generated_skeleton_passes_every_check(cli, tmp_path, skeletons, lang):
    argv = _readme_command(skeletons[lang])
    proc, data = _run(cli, tmp_path, argv)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    statuses = {(r["check"], r["status"]) for r in data["results"]}
    assert {c for c, _ in statuses} == set(REGISTRY)  # every check ran
    assert all(s in ("passed", "not_applicable") for _, s in statuses), statuses
    assert {"chi2", "weight", "reciprocity", "stability", "pdf-integral", "furnace"} <= {
        c for c, s in statuses if s == "passed"}


@needs_core
def test_planted_pdf_weights_in_the_c_skeleton_fail_chi2(cli, tmp_path, skeletons):
    d = tmp_path / "planted"
    shutil.copytree(skeletons["c"], d)
    src = d / "skeleton_bsdf.c"
    text = src.read_text()
    assert text.count(PLANTED[0]) == 1
    pattern = "".join("\\" + ch if ch in "\\*.[]^$/" else ch for ch in PLANTED[0])  # a basic regex
    subprocess.run(["sed", "-i", f"s/{pattern}/{PLANTED[1]}/", str(src)], check=True)
    assert PLANTED[1] in src.read_text()
    subprocess.run(["make", "-B", "-C", str(d)], check=True, capture_output=True)
    argv = _readme_command(d)  # the copied README names the original library: test the planted one
    argv[argv.index("--adapter") + 1] = f"lib:{d / 'libskeleton_bsdf.so'}"
    argv[argv.index("--checks") + 1] = "chi2"
    proc, data = _run(cli, tmp_path, argv)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert all(r["check"] == "chi2" and r["status"] == "failed" and r["p_value"] < 1e-6 for r in data["results"])


@needs_all_checks
def test_generated_plan_runs(cli, tmp_path, skeletons):
    proc = cli("run", str(skeletons["python"] / "plan.toml"), "--samples", "3e4", "--json", str(tmp_path / "r.json"))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    data = json.loads((tmp_path / "r.json").read_text())
    assert len(data["results"]) == 3 * len(REGISTRY)


# --- the ABI pieces, directly ----------------------------------------------------------------
def _python_skeleton(d):
    spec = importlib.util.spec_from_file_location("generated_skeleton_adapter", d / "adapter.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.SkeletonBSDF(_material())


def _directions(n: int, rng) -> np.ndarray:
    theta, phi = rng.uniform(0, np.pi / 2, n), rng.uniform(0, 2 * np.pi, n)
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], axis=1)


@pytest.mark.parametrize("lang", ["c", "cpp"])
def test_compiled_skeletons_get_three_random_numbers_and_match_python(skeletons, lang):
    lib = SharedLibraryAdapter(_adapter_spec(_readme_command(skeletons[lang])).removeprefix("lib:"), _material())
    py = _python_skeleton(skeletons["python"])
    assert lib.sample_dimension == py.sample_dimension == 3 and lib.channels == 1
    rng = np.random.default_rng(11)
    wi, u = _directions(20_000, rng), rng.random((20_000, 3))
    out = lib.sample(wi, u)
    assert len(out) == (4 if lang == "cpp" else 3)  # the pbrt-style shim reports delta flags (none here)
    if lang == "cpp":
        assert not out[3].any()
    ref = py.sample(wi, u)
    for got, want in zip(out[:3], ref, strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    ok = ref[1] > 0
    assert 0.9 < ok.mean() < 1.0  # most samples are valid, some GGX ones leave the hemisphere
    diffuse = u[:, 0] < 0.5  # the lobe choice: diffuse samples are cosine-distributed about z
    np.testing.assert_allclose(out[0][diffuse, 2], np.sqrt(1 - u[diffuse, 2]), rtol=1e-12)
    wo = _directions(20_000, rng)
    np.testing.assert_allclose(lib.eval(wi, wo), py.eval(wi, wo), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(lib.pdf(wi, wo), py.pdf(wi, wo), rtol=1e-12, atol=1e-14)


def test_planted_edit_changes_the_c_pdf_only(tmp_path, skeletons):
    d = tmp_path / "planted"
    shutil.copytree(skeletons["c"], d)
    src = d / "skeleton_bsdf.c"
    src.write_text(src.read_text().replace(*PLANTED))
    subprocess.run(["make", "-B", "-C", str(d)], check=True, capture_output=True)
    good = SharedLibraryAdapter(str(skeletons["c"] / "libskeleton_bsdf.so"), _material())
    bad = SharedLibraryAdapter(str(d / "libskeleton_bsdf.so"), _material())
    rng = np.random.default_rng(5)
    wi, wo = _directions(1000, rng), _directions(1000, rng)
    np.testing.assert_array_equal(bad.eval(wi, wo), good.eval(wi, wo))
    assert np.max(np.abs(bad.pdf(wi, wo) / good.pdf(wi, wo) - 1)) > 0.05


def test_compiled_skeletons_reject_bad_materials(skeletons):
    for lang in ("c", "cpp"):
        path = _adapter_spec(_readme_command(skeletons[lang])).removeprefix("lib:")
        for bad, key in (({"model": "ggx"}, "model"), ({"model": "skeleton", "diffuse": 0.8}, "diffuse"),
                         ({"model": "skeleton", "alpha_u": 0.0}, "alpha_u")):
            with pytest.raises(Exception, match=key) as exc:
                SharedLibraryAdapter(path, bad)
            assert type(exc.value).__name__ == "BadInputError"


# --- the command -----------------------------------------------------------------------------
def test_generated_files(skeletons):
    for lang, spec in LANGUAGES.items():
        names = {p.name for p in skeletons[lang].iterdir() if p.is_file()}
        assert {name for name, _ in spec.files} | {"README.md", "plan.toml"} <= names
        readme = (skeletons[lang] / "README.md").read_text()
        assert "{{" not in readme and str(skeletons[lang]) in readme
        argv = _readme_command(skeletons[lang])
        assert argv[0] == "check" and argv[argv.index("--checks") + 1].split(",") == sorted(REGISTRY)
    src = (skeletons["c"] / "skeleton_bsdf.c").read_text()
    assert "docs/math.md section 2" in src and "docs/math.md section 3" in src


def test_generated_python_is_ruff_clean(skeletons):
    if importlib.util.find_spec("ruff") is None:
        pytest.skip("ruff is not installed (the test extra)")
    proc = subprocess.run([sys.executable, "-m", "ruff", "check", "--no-cache", "--isolated", "--line-length", "120",
                           "--select", "E,F,W,I,B,UP,N,NPY",
                           str(skeletons["python"] / "adapter.py")], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_refuses_a_non_empty_dir_unless_forced(cli, tmp_path):
    d = tmp_path / "mine"
    d.mkdir()
    (d / "notes.txt").write_text("keep me")
    proc = cli("new-adapter", "--lang", "c", str(d))
    assert proc.returncode == 2
    assert "not empty" in proc.stderr and "--force" in proc.stderr
    assert [p.name for p in d.iterdir()] == ["notes.txt"]
    proc = cli("new-adapter", "--lang", "c", "--force", str(d))
    assert proc.returncode == 0, proc.stderr
    assert (d / "notes.txt").read_text() == "keep me" and (d / "skeleton_bsdf.c").is_file()
    (tmp_path / "empty").mkdir()
    assert cli("new-adapter", "--lang", "python", str(tmp_path / "empty")).returncode == 0
    (tmp_path / "file").write_text("x")
    proc = cli("new-adapter", "--lang", "python", str(tmp_path / "file"))
    assert proc.returncode == 2 and "is a file" in proc.stderr


def test_bad_lang_exits_2_naming_the_allowed_values(cli, tmp_path):
    proc = cli("new-adapter", "--lang", "rust", str(tmp_path / "x"))
    assert proc.returncode == 2
    assert all(f"'{lang}'" in proc.stderr for lang in LANGUAGES)
    assert not (tmp_path / "x").exists()
