"""Reports as a user sees them: CLI contract, files, EXR round trip, and the page in headless Chromium."""

from __future__ import annotations

import base64
import gzip
import json
import re

import numpy as np
import pytest

from bsdfcheck.reports.browser import find_chromium, nonblank_fraction, visit_page
from tests.conftest import run_cli
from tests.report_fixtures import GGX, failing_run, other_checks_run, passing_run

READY = re.compile(r"bsdfcheck: 3D view ready (\{.*\})")


@pytest.fixture(scope="module")
def fixtures(tmp_path_factory):
    """One passing and one failing results file, made by the real CLI (the failing one with --report)."""
    d = tmp_path_factory.mktemp("report-fixtures")
    passing, p1 = passing_run(d)
    assert p1.returncode == 0, p1.stderr
    failing, p2 = failing_run(d, extra=("--report", str(d / "failing-report")))
    return {"dir": d, "passing": passing, "failing": failing, "failing_proc": p2}


@pytest.fixture(scope="module")
def passing_report(fixtures):
    out = fixtures["dir"] / "passing-report"
    proc = run_cli("report", str(fixtures["passing"]), "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    return out


def _ready_views(visit) -> list[dict]:
    return [json.loads(m.group(1)) for m in (READY.search(t) for t in visit.console_messages) if m]


def _viewer_code(html: str) -> str:
    blobs = re.findall(r'<script type="application/octet-stream" id="bsdfcheck-vtkjs" '
                       r'data-encoding="gzip\+base64">([^<]*)</script>', html)
    assert len(blobs) == 1, f"{len(blobs)} copies of the viewer"
    return gzip.decompress(base64.b64decode(blobs[0])).decode("utf-8")


@pytest.mark.slow
def test_viewer_embedded_once_for_several_views(tmp_path):
    out = tmp_path / "three"
    _, proc = passing_run(tmp_path, samples="2e4", extra=("--wi-theta", "0,45,80", "--report", str(out)))
    assert proc.returncode == 0, proc.stderr
    html = (out / "index.html").read_text()
    code = _viewer_code(html)
    assert code.count("OfflineLocalView={") == 1
    # The viewer's favicon links (requests to kitware.github.io) are patched out.
    assert not re.search(r'\w+=document\.querySelector\("head"\);\w+&&\[16,32,96,160,196\]', code)
    assert re.search(r'\w+=null;\w+&&\[16,32,96,160,196\]', code)
    assert "OfflineLocalView={" not in html and "__vtkStyle" not in html  # no plain-text copy besides the packed one
    scenes = re.findall(r'<script type="application/octet-stream" id="(scene-[^"]+)">', html)
    assert len(scenes) == 3 and len(set(scenes)) == 3
    # One viewer (~0.4 MB packed) plus three scenes: far below three standalone export_html files (~1 MB each).
    assert len(html) < 0.6e6 + 3 * 0.4e6
    visit = visit_page(out / "index.html", settle_s=5.0, height=2600)
    assert visit.console_errors == [] and visit.external_requests == []
    assert sorted(v["id"] for v in _ready_views(visit)) == sorted(s.replace("scene-", "view-") for s in scenes)


def test_report_command_rejects_missing_and_invalid_results(tmp_path):
    proc = run_cli("report", str(tmp_path / "nope.json"), "-o", str(tmp_path / "out"))
    assert proc.returncode == 2
    assert "results" in proc.stderr and "no file at" in proc.stderr and "Traceback" not in proc.stderr
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    proc = run_cli("report", str(bad), "-o", str(tmp_path / "out"))
    assert proc.returncode == 2 and "cannot parse" in proc.stderr
    bad.write_text(json.dumps({"passed": True, "items": []}))
    proc = run_cli("report", str(bad), "-o", str(tmp_path / "out"))
    assert proc.returncode == 2 and "'results'" in proc.stderr
    assert not (tmp_path / "out" / "index.html").exists()


@pytest.mark.slow
def test_passing_report_files_and_offline_page(passing_report):
    index = passing_report / "index.html"
    html = index.read_text()
    assert (passing_report / "report.md").is_file() and (passing_report / "results.json").is_file()
    assert len(list((passing_report / "exr").glob("*.exr"))) == 3
    # Self-contained: no reference to anything outside the page (EXR downloads are relative links).
    assert not re.search(r"""(src|href)\s*=\s*["'](https?:)?//""", html)
    assert "@import" not in html and "<link" not in html
    # The vtk.js viewer is embedded once (gzip + base64), and the page carries one scene for its one chi2 result.
    assert _viewer_code(html).count("OfflineLocalView={") == 1
    assert len(re.findall(r'<script type="application/octet-stream" id="scene-', html)) == 1
    assert "PASSED: all 1 checks passed" in html


@pytest.mark.slow
def test_passing_report_in_chromium_draws_the_lobe(passing_report, tmp_path):
    assert find_chromium(), "chromium is part of the project's set-up (scripts/setup.sh)"
    shot = tmp_path / "passing.png"
    visit = visit_page(passing_report / "index.html", screenshot=shot, settle_s=4.0)
    assert visit.console_errors == []
    assert visit.external_requests == []
    views = _ready_views(visit)
    assert len(views) == 1 and views[0]["actors"] >= 5, visit.console_messages
    v = views[0]
    region = (v["x"] + 2, v["y"] + 2, v["x"] + v["w"] - 2, v["y"] + v["h"] - 2)
    assert v["y"] + v["h"] <= 900, "the first 3D view should be on the first screen"
    # The live WebGL canvas (the static PNG is hidden once the viewer is up) shows the lobe and arrows.
    assert nonblank_fraction(shot, region) > 0.05


def test_failing_run_report_shows_failure_first(fixtures, tmp_path):
    proc = fixtures["failing_proc"]
    assert proc.returncode == 1, proc.stdout + proc.stderr  # --report does not change the exit code
    assert "report written to" in proc.stdout
    out = fixtures["dir"] / "failing-report"
    index = (out / "index.html").read_text()
    # Two materials: an index plus one page per material; the failing material is listed first.
    pages = sorted(p.name for p in out.glob("material-*.html"))
    assert len(pages) == 2 and pages[0].endswith(re.sub(r"[^A-Za-z0-9._-]+", "_", GGX) + ".html")
    assert index.index("FAILED: 1 of 2 checks failed") < index.index("id='failures'") < index.index("<h2>Summary")
    rows = re.findall(r'<tr class="(passed|failed|error)">', index)
    assert rows == ["failed", "passed"]
    assert "sampled directions do not follow pdf()" in index
    md = (out / "report.md").read_text()
    assert md.startswith("## bsdfcheck: FAILED (1/2 checks passed)")
    assert md.index("**Failures**") < md.index("| status |")
    table = [ln for ln in md.splitlines() if ln.startswith("| FAIL") or ln.startswith("| PASS")]
    assert table[0].startswith("| FAIL") and GGX in table[0] and "do not follow pdf()" in table[0]

    shot = tmp_path / "failing.png"
    visit = visit_page(out / pages[0], screenshot=shot, settle_s=4.0)
    assert visit.console_errors == [] and visit.external_requests == []
    views = _ready_views(visit)
    assert len(views) == 1
    # The red verdict banner is on top of the page.
    img = np.asarray(__import__("PIL.Image", fromlist=["Image"]).open(shot).convert("RGB"))
    top = img[:250, 40:400].astype(int)
    red_rows = ((top[..., 0] > 150) & (top[..., 1] < 90) & (top[..., 2] < 90)).mean(axis=1) > 0.9
    assert red_rows.sum() >= 20, "a red FAILED banner at least 20 px high within the top 250 px"


@pytest.mark.slow
def test_exr_round_trip_with_metadata(passing_report, fixtures):
    import OpenImageIO

    run = json.loads(fixtures["passing"].read_text())
    r = run["results"][0]
    n_z, n_phi = r["data"]["shape"]
    obs = np.asarray(r["data"]["observed"], dtype=np.float64).reshape(n_z, n_phi)
    exp = np.asarray(r["data"]["expected"], dtype=np.float64).reshape(n_z, n_phi)
    found = {}
    for path in (passing_report / "exr").glob("*.exr"):
        inp = OpenImageIO.ImageInput.open(str(path))
        assert inp is not None, OpenImageIO.geterror()
        spec = inp.spec()
        pixels = inp.read_image(format="float")
        inp.close()
        assert spec.format == OpenImageIO.FLOAT and spec.nchannels == 1
        assert (spec.width, spec.height) == (n_phi, n_z)
        assert spec.getattribute("bsdfcheck:material") == GGX
        assert spec.getattribute("bsdfcheck:wi_theta_deg") == pytest.approx(45.0)
        assert spec.getattribute("bsdfcheck:wi_phi_deg") == pytest.approx(30.0)
        assert spec.getattribute("bsdfcheck:N") == r["samples"]
        assert spec.getattribute("bsdfcheck:p_value") == pytest.approx(r["p_value"], rel=1e-6)
        found[spec.getattribute("bsdfcheck:quantity")] = np.flipud(pixels[:, :, 0].astype(np.float64))
    assert set(found) == {"observed", "expected", "residual"}
    np.testing.assert_array_equal(found["observed"], obs)
    np.testing.assert_allclose(found["expected"], exp, rtol=1e-6)
    pos = exp > 0
    np.testing.assert_allclose(found["residual"][pos], (obs[pos] - exp[pos]) / np.sqrt(exp[pos]), rtol=1e-5, atol=1e-6)


@pytest.mark.slow
def test_other_checks_render_generically(fixtures, tmp_path):
    mixed = other_checks_run(tmp_path, fixtures["passing"])
    out = tmp_path / "mixed-report"
    proc = run_cli("report", str(mixed), "-o", str(out))
    assert proc.returncode == 0, proc.stderr
    html = (out / "index.html").read_text()
    order = re.findall(r'<section class="card (\w+)" id="r\d+-([\w-]+)"', html)
    assert [s for s, _ in order[:2]] == ["failed", "failed"]
    assert {c for _, c in order[:2]} == {"reciprocity", "stability"}
    assert {c for _, c in order} == {"chi2", "weight", "reciprocity", "furnace", "stability", "calibrate"}
    for caption in ("rel_errors: histogram", "albedo against cos_theta_i", "p_values: histogram (uniform if"):
        assert caption in html
    # The stability sweep's failing case is the first row of its table.
    table = html[html.index("<h4>cases</h4>"):]
    assert table.index('<tr class="bad">') < table.index('<tr class="">')
    visit = visit_page(out / "index.html", settle_s=3.0, height=4000)  # the chi2 card comes last
    assert visit.console_errors == [] and visit.external_requests == []
    assert len(_ready_views(visit)) == 1


def test_report_sink_failure_keeps_exit_code(tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    _, proc = passing_run(tmp_path, samples="2e4", extra=("--report", str(blocker / "sub")))
    assert proc.returncode == 0
    assert "report warning" in proc.stderr and "Traceback" not in proc.stderr


def test_no_3d_report_has_no_viewer(fixtures, tmp_path):
    proc = run_cli("report", str(fixtures["passing"]), "-o", str(tmp_path / "r"), "--no-3d")
    assert proc.returncode == 0, proc.stderr
    html = (tmp_path / "r" / "index.html").read_text()
    assert "OfflineLocalView" not in html and html.count("data:image/png;base64,") == 3
