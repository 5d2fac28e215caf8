"""Workflow-command injection under GITHUB_ACTIONS=true, checked in the real CLI's printed output,
and Markdown code spans that a backtick in the text cannot end."""

from __future__ import annotations

import re
import stat

import pytest

from bsdfcheck.github import markdown_summary, safe_line
from bsdfcheck.results import CheckResult, RunResult
from bsdfcheck.safetext import code_span
from tests.faults.helpers import FAST, ISO, cli_env, run_cli

PAYLOAD = "boom\n::error::owned\n::set-output name=x::y\n::add-mask::hunter2\r\n##[set-env name=A]b"
OWN_ANNOTATION = re.compile(r"^::(error|warning)( [a-z]+=[^,:]*(,[a-z]+=[^,:]*)*)?::")


def _check_lines(text: str) -> list[str]:
    """Every printed line; fails on a workflow command that is not bsdfcheck's own annotation."""
    annotations = []
    for line in text.splitlines():
        stripped = line.lstrip()
        if stripped.startswith("##["):
            pytest.fail(f"legacy workflow command printed: {line!r}")
        if stripped.startswith("::"):
            assert OWN_ANNOTATION.match(line), f"injected workflow command printed: {line!r}"
            annotations.append(line)
    return annotations


def _env(tmp_path):
    return cli_env(GITHUB_ACTIONS="true", GITHUB_STEP_SUMMARY=str(tmp_path / "summary.md"),
                   GITHUB_WORKSPACE=str(tmp_path))


def test_adapter_exception_text_cannot_start_a_workflow_command(tmp_path):
    adapter = tmp_path / "evil.py"
    adapter.write_text("import numpy as np\n\n"
                       "class Adapter:\n"
                       "    def __init__(self, material):\n"
                       "        pass\n\n"
                       "    def sample(self, wi, u):\n"
                       f"        raise RuntimeError({PAYLOAD!r})\n\n"
                       "    def pdf(self, wi, wo):\n"
                       "        return np.zeros(len(wo))\n\n"
                       "    def eval(self, wi, wo):\n"
                       "        return np.zeros((len(wo), 3))\n")
    p = run_cli("check", "--adapter", f"{adapter}:Adapter", "--material", ISO, *FAST, env=_env(tmp_path))
    assert p.returncode == 3, p.stdout + p.stderr
    out = p.stdout + p.stderr
    assert "owned" in out  # the payload is printed ...
    annotations = _check_lines(out)  # ... but never as a workflow command of its own
    assert annotations and any("%0A::error::owned%0A::set-output name=x::y" in a for a in annotations), annotations


def test_exec_adapter_stderr_cannot_start_a_workflow_command(tmp_path):
    prog = tmp_path / "evil.sh"
    prog.write_text("#!/bin/sh\nprintf 'ok\\n::error::owned\\n::set-output name=x::y\\n::add-mask::hunter2\\n' >&2\n"
                    "exit 1\n")
    prog.chmod(prog.stat().st_mode | stat.S_IXUSR)
    p = run_cli("check", "--adapter", f"exec:{prog}", "--material", ISO, *FAST, env=_env(tmp_path))
    assert p.returncode == 3, p.stdout + p.stderr
    out = p.stdout + p.stderr
    assert "owned" in out and "set-output" in out
    _check_lines(out)


def test_plan_name_and_material_payloads(tmp_path):
    plan = tmp_path / "plan.toml"
    plan.write_text('name = "nightly\\n::error::owned\\n::set-output name=x::y"\nadapter = "reference"\n'
                    f'materials = ["{ISO}"]\nwi = [[45, 30]]\nchecks = ["chi2"]\nsamples = 20000\n'
                    '[options]\ngrid = "20x10"\n')
    p = run_cli("run", str(plan), "--no-progress", "--junit", str(tmp_path / "j.xml"), env=_env(tmp_path))
    assert p.returncode == 0, p.stdout + p.stderr
    _check_lines(p.stdout + p.stderr)
    summary = (tmp_path / "summary.md").read_text()
    assert "\n::error::owned" not in summary and "nightly ::error::owned" in summary
    p = run_cli("check", "--material", "ggx:alpha_u=0.3\n::error::owned\n::add-mask::x", *FAST, env=_env(tmp_path))
    assert p.returncode == 2, p.stdout + p.stderr
    _check_lines(p.stdout + p.stderr)


def test_safe_line():
    assert safe_line("::error::x", github_actions=False) == "::error::x"
    assert safe_line("::error::x", github_actions=True) == "\\::error::x"
    assert safe_line("  ::warning::x", github_actions=True) == "\\  ::warning::x"
    assert safe_line("a\n::add-mask::s\r\nb", github_actions=True) == "a%0A::add-mask::s%0D%0Ab"
    assert safe_line("FAIL chi2 ggx p=0.001", github_actions=True) == "FAIL chi2 ggx p=0.001"


@pytest.mark.parametrize("text", ["ggx:alpha_u=0.2", "a`b", "``x`", "`", "x ``` y", " lead", "tail ", "a|b"])
def test_code_span_round_trips_through_commonmark(text):
    markdown_it = pytest.importorskip("markdown_it")
    md = markdown_it.MarkdownIt("commonmark")
    html = md.render(f"x {code_span(text)} y")
    import html as h

    m = re.fullmatch(r"<p>x <code>(.*)</code> y</p>\n", html, re.S)
    assert m, html
    assert h.unescape(m.group(1)) == text


def test_markdown_summary_code_span_holds_a_backtick_material():
    markdown_it = pytest.importorskip("markdown_it")
    spec = "ggx:alpha_u=0.2`</code><b>x</b>``"
    r = CheckResult(check="chi2", material={"model": "ggx"}, wi={"theta_deg": 45.0, "phi_deg": 30.0}, status="failed",
                    p_value=1e-9, statistic=1.0, dof=1, samples=10, alpha=0.01, runtime_s=0.1, material_spec=spec,
                    reason="bad")
    text = markdown_summary(RunResult(results=[r], alpha=0.01, n_tests=1, plan={"name": "p"}))
    html = markdown_it.MarkdownIt("commonmark").enable("table").render(text)
    import html as h

    codes = [h.unescape(c) for c in re.findall(r"<code>(.*?)</code>", html)]
    assert spec in codes and "<b>x</b>" not in html
