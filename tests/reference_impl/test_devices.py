"""OpenCL device selection: ``--device cpu|gpu|INDEX``, the ``device`` plan option, ``bsdfcheck devices``.

The selection logic is tested on a fake device list (a GPU and a CPU), so it runs on machines
without a GPU; the CLI tests use the devices that exist here.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from bsdfcheck.errors import BadInputError
from bsdfcheck.plans import parse_device, plan_from_dict, plan_with_device, validate_options
from tests.conftest import run_cli

ob = pytest.importorskip("bsdfcheck.reference_impl.opencl_backend")

GGX = "ggx:alpha_u=0.2,alpha_v=0.05"


def _dev(index: int, kind: str, fp64: bool = True, name: str = "dev") -> dict:
    return {"index": index, "platform": "Fake", "name": f"{name}{index}", "kind": kind, "compute_units": 4,
            "fp64": fp64, "global_mem_bytes": 2**30}


@pytest.mark.parametrize(("text", "value"), [("cpu", "cpu"), ("GPU", "gpu"), ("auto", "auto"), ("0", 0), ("12", 12),
                                             (3, 3)])
def test_device_values_parse(text, value):
    assert parse_device(text) == value


@pytest.mark.parametrize("bad", ["tpu", "-1", "1.5", "", -2, 1.0, True, None])
def test_bad_device_values_are_bad_input(bad):
    with pytest.raises(BadInputError) as err:
        parse_device(bad)
    assert err.value.parameter == "--device" and "cpu | gpu" in err.value.allowed


def test_the_plan_option_is_validated_and_set_by_the_flag():
    assert validate_options({"device": "GPU"}) == {"device": "gpu"}
    with pytest.raises(BadInputError, match="options.device"):
        validate_options({"device": "fpga"})
    plan = plan_from_dict({"adapter": "reference", "materials": [GGX], "wi": [[45, 30]], "checks": ["chi2"],
                           "options": {"grid": [20, 10]}})
    tasks = plan_with_device(plan, 0).tasks()
    assert [t.options["device"] for t in tasks] == [0] and tasks[0].options["grid"] == (20, 10)
    assert [t.seed for t in tasks] == [t.seed for t in plan.tasks()]  # the device does not change seeds


def test_resolve_picks_the_kind_float64_first(monkeypatch):
    devices = [_dev(0, "cpu"), _dev(1, "gpu", fp64=False), _dev(2, "gpu")]
    monkeypatch.setattr(ob, "list_devices", lambda: devices)
    assert ob.resolve_device("gpu") == 2
    assert ob.resolve_device("cpu") == 0
    assert ob.resolve_device(1) == 1 and ob.resolve_device("1") == 1
    assert ob.resolve_device(None) is None and ob.resolve_device("auto") is None


def test_a_missing_device_names_what_exists(monkeypatch):
    monkeypatch.setattr(ob, "list_devices", lambda: [_dev(0, "cpu", name="pthread")])
    with pytest.raises(ob.DeviceError, match=r"no OpenCL GPU device; devices: 0: cpu 'pthread0' \(Fake"):
        ob.resolve_device("gpu")
    with pytest.raises(ob.DeviceError, match="no OpenCL device 3"):
        ob.resolve_device(3)
    with pytest.raises(ValueError, match="auto, cpu, gpu or an index"):
        ob.resolve_device("fpga")


def _has(kind: str) -> bool:
    return any(d["kind"] == kind for d in ob.list_devices())


@pytest.mark.skipif(_has("gpu"), reason="this machine has a GPU")
def test_gpu_without_a_gpu_exits_2_naming_the_flag_and_the_devices(tmp_path):
    proc = run_cli("check", "--material", GGX, "--samples", "1e4", "--device", "gpu", "--no-progress",
                   "--json", str(tmp_path / "r.json"))
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "--device" in proc.stderr and "no OpenCL GPU device" in proc.stderr
    for d in ob.list_devices():
        assert d["name"] in proc.stderr
    assert not (tmp_path / "r.json").exists()  # nothing ran


@pytest.mark.parametrize("value", ["99", "tpu"])
def test_a_device_that_does_not_exist_or_parse_exits_2(value):
    proc = run_cli("check", "--material", GGX, "--samples", "1e4", "--device", value, "--no-progress")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "--device" in proc.stderr


def test_a_plan_naming_a_missing_device_exits_2(tmp_path):
    plan = tmp_path / "p.toml"
    plan.write_text(f'adapter = "reference"\nmaterials = ["{GGX}"]\nwi = [[45, 30]]\nsamples = 10000\n'
                    '[options]\ndevice = 99\n')
    proc = run_cli("run", str(plan), "--no-progress")
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "--device" in proc.stderr and "no OpenCL device 99" in proc.stderr


@pytest.mark.skipif(not ob.list_devices(), reason="no OpenCL device")
def test_cpu_and_an_index_give_the_default_results(tmp_path):
    def run(*extra: str) -> list[dict]:
        out = tmp_path / "r.json"
        proc = run_cli("check", "--material", GGX, "--wi-theta", "0,60", "--samples", "1e5", "--grid", "20x10",
                       "--no-progress", "--quiet", "--json", str(out), *extra)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        return [(r["seed"], r["statistic"], r["p_value"]) for r in json.loads(out.read_text())["results"]]

    default = run()
    index = next(d["index"] for d in ob.list_devices() if d["fp64"])
    assert run("--device", str(index)) == default
    if _has("cpu"):
        assert run("--device", "cpu") == default


def test_devices_lists_every_device_with_its_index():
    proc = run_cli("devices")
    assert proc.returncode == 0, proc.stderr
    devices = ob.list_devices()
    if not devices:
        assert "no OpenCL device" in proc.stdout
    for d in devices:
        line = next(x for x in proc.stdout.splitlines() if d["name"] in x)
        assert line.split()[:2] == [str(d["index"]), d["kind"]]
    js = run_cli("devices", "--json")
    assert js.returncode == 0 and json.loads(js.stdout) == devices


@pytest.mark.skipif(not ob.list_devices(), reason="no OpenCL device")
def test_the_sampler_runs_on_the_named_device():
    from bsdfcheck.domain import sphere_domain

    index = next(d["index"] for d in ob.list_devices() if d["fp64"])
    wi = np.array([0.5, 0.2, np.sqrt(1 - 0.29)])
    mat = {"model": "ggx", "alpha_u": 0.3, "alpha_v": 0.3}
    named = ob.OpenCLSampler(mat, "float64", device=index)
    assert named.device == index
    assert np.array_equal(named.histogram(wi, 100_000, 7, sphere_domain(20, 10)),
                          ob.OpenCLSampler(mat, "float64").histogram(wi, 100_000, 7, sphere_domain(20, 10)))


def test_cpu_without_opencl_runs_numpy_and_gpu_is_bad_input(monkeypatch):
    from bsdfcheck.adapters.reference import ReferenceAdapter

    monkeypatch.setattr(ob, "opencl_available", lambda: False)
    monkeypatch.setattr(ob, "list_devices", lambda: [])
    assert ReferenceAdapter({"model": "ggx", "alpha": 0.3}, device="cpu").fast_path == "numpy"
    with pytest.raises(BadInputError, match="--device"):
        _ = ReferenceAdapter({"model": "ggx", "alpha": 0.3}, device="gpu").fast_path


@pytest.mark.parametrize("value", ["99", "tpu"] + ([] if _has("gpu") else ["gpu"]))
def test_calibrate_takes_device_and_exits_2_for_one_that_does_not_exist(value, tmp_path):
    proc = run_cli("calibrate", "--material", GGX, "--samples", "1e4", "--seeds", "2", "--device", value,
                   "--json", str(tmp_path / "c.json"))
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "--device" in proc.stderr
    if value != "tpu":
        assert ("no OpenCL device 99" if value == "99" else "no OpenCL GPU device") in proc.stderr
    assert not (tmp_path / "c.json").exists()  # nothing ran


@pytest.mark.skipif(not ob.list_devices(), reason="no OpenCL device")
def test_calibrate_on_cpu_and_an_index_gives_the_default_p_values(tmp_path):
    def run(*extra: str) -> list[float]:
        out = tmp_path / "c.json"
        proc = run_cli("calibrate", "--material", GGX, "--samples", "1e5", "--seeds", "3", "--json", str(out), *extra)
        assert proc.returncode in (0, 1), proc.stdout + proc.stderr
        return json.loads(out.read_text())["calibration"][0]["p_values"]

    default = run()
    assert len(default) == 3
    index = next(d["index"] for d in ob.list_devices() if d["fp64"])
    assert run("--device", str(index)) == default
    if _has("cpu"):
        assert run("--device", "cpu") == default
