"""The CI templates of docs/ci.md parse and do what the text says they do."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

yaml = pytest.importorskip("yaml")

DOC = Path(__file__).resolve().parents[2] / "docs" / "ci.md"
SYSTEM_LIBS = ("libegl1", "libgl1", "libosmesa6", "libxrender1")


def _blocks(lang: str) -> list[str]:
    return re.findall(rf"^```{lang}\n(.*?)^```", DOC.read_text(), flags=re.S | re.M)


def _templates() -> dict[str, dict]:
    docs = [yaml.safe_load(b) for b in _blocks("yaml")]
    github = [d for d in docs if "jobs" in d]
    gitlab = [d for d in docs if "bsdfcheck" in d and "script" in d["bsdfcheck"]]
    assert len(github) == 1 and len(gitlab) == 1 and len(docs) == 2
    return {"github": github[0], "gitlab": gitlab[0]}


def _installs_from_the_repository(text: str) -> None:
    installs = re.findall(r"pip install [^\n]*", text)
    assert installs
    for line in installs:
        assert "$BSDFCHECK" in line or "@ git+" in line or "./" in line, line
    assert "@ git+https://github.com/" in text


def test_github_actions_template():
    wf = _templates()["github"]
    assert set(wf.get("on", wf.get(True))) == {"push", "pull_request"}  # YAML 1.1 reads 'on' as True
    assert wf["permissions"] == {"contents": "read"}
    job = wf["jobs"]["bsdf"]
    assert job["permissions"] == {"contents": "read", "checks": "write"}
    steps = job["steps"]
    uses = [s.get("uses", "") for s in steps]
    setup = steps[uses.index("actions/setup-python@v5")]["with"]
    assert setup["cache"] == "pip"
    runs = "\n".join(s.get("run", "") for s in steps)
    assert all(lib in runs for lib in SYSTEM_LIBS)
    _installs_from_the_repository(runs + "\n" + wf["env"]["BSDFCHECK"])
    assert "pip install \"$BSDFCHECK\"" in runs
    # The database is saved and uploaded whatever the gate's verdict.
    save = steps[uses.index("actions/cache/save@v4")]
    upload = steps[uses.index("actions/upload-artifact@v4")]
    for step in (save, upload):
        assert step["if"] == "always()" and "results.sqlite" in step["with"]["path"]
    restore = steps[uses.index("actions/cache/restore@v4")]
    assert restore["with"]["key"] == save["with"]["key"]
    assert uses.index("actions/cache/restore@v4") < [i for i, s in enumerate(steps) if "bsdfcheck run" in
                                                     s.get("run", "")][0]
    junit = steps[[i for i, u in enumerate(uses) if u.startswith("mikepenz/action-junit-report")][0]]
    assert junit["if"] == "always()"  # the step that needs checks: write


def test_gitlab_template():
    job = _templates()["gitlab"]["bsdfcheck"]
    assert "PIP_CACHE_DIR" in job["variables"]
    pip_cache = [c for c in job["cache"] if ".cache/pip" in c["paths"]]
    db_cache = [c for c in job["cache"] if "results.sqlite" in c["paths"]]
    assert pip_cache and db_cache and db_cache[0]["when"] == "always"
    assert job["artifacts"]["when"] == "always" and "results.sqlite" in job["artifacts"]["paths"]
    assert job["artifacts"]["reports"]["junit"] == "out/junit.xml"
    before = "\n".join(job["before_script"])
    assert all(lib in before for lib in SYSTEM_LIBS)
    _installs_from_the_repository(before + "\n" + job["variables"]["BSDFCHECK"])


def test_jenkins_template():
    (jenkinsfile,) = _blocks("groovy")
    assert jenkinsfile.count("{") == jenkinsfile.count("}")
    post = jenkinsfile[jenkinsfile.index("post {"):]
    assert "always" in post and "junit" in post and "results.sqlite" in post
    assert "lastCompleted()" in jenkinsfile  # the last build's database, also when it failed
    assert all(lib in jenkinsfile for lib in SYSTEM_LIBS)
    _installs_from_the_repository(jenkinsfile)


def test_no_template_installs_from_a_package_index():
    text = "\n".join(_blocks("yaml") + _blocks("groovy") + _blocks("bash"))
    lines = re.findall(r"pip install [^\n]*", text)
    assert len(lines) >= 5
    for line in lines:  # a bare requirement 'bsdfcheck' or 'bsdfcheck[extras]' (without '@ URL') would use an index
        assert not re.search(r"pip install \"?bsdfcheck(\[[^\]]*\])?(\"|\s*$|\s+(?!@))", line), line
