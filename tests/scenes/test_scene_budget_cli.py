"""The coverage budget split with its floor, and the `bsdfcheck scene` command (plan, --run, bad input)."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

from bsdfcheck.cli import main
from bsdfcheck.plans import load_plan
from bsdfcheck.scenes.budget import floor_samples, noncentrality, split_budget, split_for_seconds
from bsdfcheck.statistics import min_detectable_effect

DATA = Path(__file__).resolve().parents[1] / "data" / "scenes" / "pbrt"


def test_split_by_coverage_after_the_floor():
    cov, tasks = {"wall": 0.6, "ball": 0.3, "ring": 0.01}, {"wall": 10, "ball": 10, "ring": 5}
    s = split_budget(cov, tasks, total=10_000_000, floor=50_000)
    # floors first (2.5e6 samples), the remaining 7.5e6 by coverage share
    left = 10_000_000 - 50_000 * 25
    assert s["wall"].samples == (50_000 * 10 + left * 0.6 / 0.91) // 10
    assert s["ring"].samples == (50_000 * 5 + left * 0.01 / 0.91) // 5
    assert all(x.meets_floor for x in s.values())
    assert sum(x.total for x in s.values()) <= 10_000_000
    # the tiny BSDF still reaches the floor although its coverage share alone would not
    assert s["ring"].samples >= 50_000 > 10_000_000 * 0.01 / 0.91 / 5


def test_a_budget_below_the_floors_scales_them_and_says_so():
    s = split_budget({"a": 0.9, "b": 0.1}, {"a": 4, "b": 4}, total=400_000, floor=200_000)
    assert s["a"].samples == s["b"].samples == 50_000
    assert not s["a"].meets_floor


def test_the_floor_buys_the_stated_effect():
    alpha = 1e-4
    n = floor_samples(0.05, alpha)
    # at the floor chi2's minimum detectable effect (default grid dof) is the requested one
    assert min_detectable_effect(n, 4999, alpha) == pytest.approx(0.05, rel=1e-3)
    lam = noncentrality(alpha)
    s = split_budget({"a": 1.0}, {"a": 1}, total=4 * n, floor=n, lam=lam)
    assert s["a"].mde_w == pytest.approx(0.025, rel=1e-3)  # 4x the samples: half the effect


def test_split_for_seconds_finds_the_largest_total_that_fits():
    cov, tasks = {"a": 0.5, "b": 0.5}, {"a": 2, "b": 2}

    def cost(samples):  # 1 s per 1e6 samples per task, 0.1 s fixed per task
        return sum(tasks[i] * (0.1 + n * 1e-6) for i, n in samples.items())

    s = split_for_seconds(cov, tasks, 10.0, cost, floor=1000)
    spent = cost({i: x.samples for i, x in s.items()})
    assert 9.7 <= spent <= 10.0


def test_scene_command_writes_a_plan_run_loads(tmp_path, capsys):
    out = tmp_path / "plan.toml"
    code = main(["scene", str(DATA / "room.pbrt"), "-o", str(out), "--samples", "2e6"])
    assert code == 0
    table = capsys.readouterr().out
    assert "gold" in table and "not tested: unused: no shape refers to it" in table
    plan = load_plan(out)
    assert [c.materials[0]["alpha_u"] for c in plan.cases] == [0.2, 0.04]
    tasks = sum(len(c.wi) * len(c.checks) for c in plan.cases)
    assert sum(c.samples * len(c.wi) * len(c.checks) for c in plan.cases) <= 2_000_000
    assert tasks > 0 and "share:" in out.read_text()


def test_scene_to_stdout_is_a_plan_too(tmp_path, capsys):
    assert main(["scene", str(DATA / "scoped.pbrt"), "--samples", "1e6"]) == 0
    d = tomllib.loads(capsys.readouterr().out)
    assert {c["materials"][0]["model"] for c in d["cases"]} == {"ggx"}
    assert len(d["cases"]) == 2  # conductor#0 and brushed; diffuse untested, spare unused


def test_scene_run_end_to_end_with_json_and_scene_view(tmp_path, capsys):
    scene = tmp_path / "tiny.pbrt"
    scene.write_text('LookAt 0 0 3 0 0 0 0 1 0\nCamera "perspective" "float fov" 40\n'
                     'Film "rgb" "integer xresolution" 16 "integer yresolution" 12\nWorldBegin\n'
                     'MakeNamedMaterial "metal" "string type" "conductor" "float roughness" 0.09\n'
                     'NamedMaterial "metal"\nShape "sphere" "float radius" 0.8\n')
    js, rep = tmp_path / "r.json", tmp_path / "report"
    code = main(["scene", str(scene), "--run", "--samples", "40000", "--checks", "chi2,weight", "--min-effect", "1",
                 "--json", str(js), "--report", str(rep), "--quiet", "--no-progress"])
    assert code == 0, capsys.readouterr()
    results = json.loads(js.read_text())["results"]
    assert results and all(r["status"] == "passed" for r in results)
    assert [r["material"]["alpha_u"] for r in results] == pytest.approx([0.3] * len(results))  # sqrt(0.09)
    assert (rep / "scene.png").stat().st_size > 0
    html = (rep / "scene.html").read_text()
    assert "metal" in html and "passed" in html
    assert "<a href='scene.html'>Scene view</a>" in (rep / "index.html").read_text()  # linked from the report


@pytest.mark.parametrize("argv, words", [
    (["scene", "missing.pbrt"], "no such scene file"),
    (["scene", str(DATA / "room.pbrt"), "--budget", "5", "--samples", "1e6"], "one of them"),
    (["scene", str(DATA / "room.pbrt"), "-D", "x=1"], "Mitsuba $variables"),
    (["scene", str(DATA / "room.pbrt"), "-D", "novalue"], "name=value"),
    (["scene", str(DATA / "room.pbrt"), "--checks", "nope"], "nope"),
])
def test_bad_input_exits_2_without_traceback(argv, words, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert words in err and "Traceback" not in err


def test_parse_error_names_file_and_line(tmp_path, capsys):
    p = tmp_path / "bad.pbrt"
    p.write_text('WorldBegin\n\nShape "sphere" "float radius" [ 1\n')
    assert main(["scene", str(p)]) == 2
    assert "bad.pbrt:3" in capsys.readouterr().err


def test_unknown_flag_exits_2(capsys):
    with pytest.raises(SystemExit) as e:
        main(["scene", str(DATA / "room.pbrt"), "--frobnicate"])
    assert e.value.code == 2


def test_nothing_testable_exits_2(tmp_path, capsys):
    p = tmp_path / "d.pbrt"
    p.write_text('WorldBegin\nShape "sphere" "float radius" 100\n')  # default diffuse, no --adapter
    assert main(["scene", str(p)]) == 2
    assert "--adapter" in capsys.readouterr().err


def test_mitsuba_without_the_reader_is_a_clear_error(tmp_path, capsys):
    p = tmp_path / "s.xml"
    p.write_text('<scene version="3.0.0"/>')
    code = main(["scene", str(p)])
    err = capsys.readouterr().err
    try:
        import bsdfcheck.scenes.mitsuba_scene  # noqa: F401
    except ModuleNotFoundError:
        assert code == 2 and "Mitsuba scenes: not available" in err


def test_scene_budget_uses_the_pilot_and_states_what_it_bought(tmp_path, capsys):
    out = tmp_path / "plan.toml"
    assert main(["scene", str(DATA / "lookdown.pbrt"), "--budget", "4", "--checks", "chi2", "-o", str(out)]) == 0
    text = out.read_text()
    assert "# budget 4 s:" in text and "pilot" in text and "buys: chi2 detects w >=" in text
    plan = load_plan(out)
    assert len(plan.cases) == 1 and plan.cases[0].samples >= 100
