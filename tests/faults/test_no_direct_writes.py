"""Every file output goes through bsdfcheck.fileio (atomic): no other file-writing call in the package.

The scan is over the AST of every module of the installed folders (harness/, adapters/, reports/,
reference_impl/). A call counts as a file write when it is ``open(..., mode)`` with a writing mode,
``os.open``, a ``Path.write_text``/``write_bytes``, a ``.write``/``.writelines`` on anything, a
numpy/matplotlib/pyvista/JSON/pickle saver, or ``os.replace``/``os.rename``/``shutil`` copies.
ALLOWED lists the calls that must stay (each with why: they write to a pipe, a terminal or
memory, or inside ``fileio.replacing``).
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGE_DIRS = ("harness", "adapters", "reports", "reference_impl")

WRITE_ATTRS = {"write_text", "write_bytes", "write", "writelines", "save", "savez", "savez_compressed", "savetxt",
               "tofile", "savefig", "dump", "to_csv", "screenshot", "export_vtksz", "export_html", "write_image",
               "rename", "mkstemp", "NamedTemporaryFile"}
#: ``.replace`` is mostly ``str.replace``; of the renames only ``os.replace`` is recognised by name.
RENAMES = {"os.replace", "os.rename", "os.renames", "shutil.copy", "shutil.copyfile", "shutil.copy2",
           "shutil.copytree", "shutil.move"}

#: (file, the call's function as source text) -> why it may stay outside fileio.py.
ALLOWED = {
    ("harness/cli.py", "bar[0].write"): "tqdm's write: a line to the terminal (stderr), not a file",
    ("harness/console.py", "self.bar.write"): "SampleProgress: tqdm's write, a terminal line (stderr)",
    ("harness/cli.py", "out.write"): "an output of the composer (Output.write), which writes through fileio",
    ("adapters/process.py", "proc.stdin.write"): "the exec: adapter's stdin pipe, not a file",
    ("adapters/process.py", "os.write"): "the exec: adapter's stdin pipe (file descriptor of a pipe)",
    ("harness/junit.py", "build_junit(run, counted=counted).write"):
        "junitparser writes into an io.BytesIO; fileio writes the bytes",
    ("reports/images.py", "fig.savefig"): "matplotlib renders a PNG into an io.BytesIO embedded in the page",
    ("reports/images.py", "OpenImageIO.ImageOutput.create"): "opens the temporary path of fileio.replacing",
    ("reports/images.py", "out.open"): "OpenImageIO opens the temporary path of fileio.replacing",
    ("reports/images.py", "out.write_image"): "OpenImageIO writes the temporary path of fileio.replacing",
    ("reports/lobe3d.py", "plotter.screenshot"): "pyvista renders the PNG fallback into an io.BytesIO",
    ("adapters/sample_file.py", "np.savez_compressed"): "numpy writes the temporary path of fileio.replacing",
    ("harness/console.py", "os.open"): "opens os.devnull to silence a closed stdout (EPIPE), writes no file",
    ("harness/console.py", "self.inner.write"): "forwards to sys.stdout (the terminal or a pipe), not a file",
    ("reports/scene_view.py", "fig.savefig"): "matplotlib renders the scene view PNG into an io.BytesIO",
    ("harness/service/client.py", "tarfile.open"): "tars the report folder into an io.BytesIO (the upload body)",
    ("harness/service/client.py", "out.write"): "builds the multipart body in an io.BytesIO, not a file",
    ("harness/service/archive.py", "os.open"): "extracts an upload into a new folder (O_EXCL | O_NOFOLLOW, "
                                               "size-capped) that is removed whole on any failure",
    ("harness/service/archive.py", "out.write"): "the size-capped copy of one member into that new folder",
}


def _writing_open(call: ast.Call) -> bool:
    mode = call.args[1] if len(call.args) > 1 else next((k.value for k in call.keywords if k.arg == "mode"), None)
    if mode is None:
        return False
    if isinstance(mode, ast.Constant) and isinstance(mode.value, str):
        return any(c in mode.value for c in "wax+")
    return True  # a computed mode: cannot tell, so it must be listed


def file_writes(path: Path) -> list[tuple[str, int]]:
    """``(function source, line)`` of every call in ``path`` that may write a file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    found = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        name = ast.unparse(f)
        if isinstance(f, ast.Name) and f.id == "open":
            if _writing_open(node):
                found.append((name, node.lineno))
        elif name in RENAMES or name in ("ImageOutput.create", "OpenImageIO.ImageOutput.create"):
            found.append((name, node.lineno))
        elif isinstance(f, ast.Attribute):
            if f.attr == "open" and (name == "os.open" or _writing_open(node)):
                found.append((name, node.lineno))
            elif f.attr in WRITE_ATTRS:
                found.append((name, node.lineno))
    return sorted(found, key=lambda t: t[1])


def package_files() -> list[Path]:
    return sorted(p for d in PACKAGE_DIRS for p in (ROOT / d).rglob("*.py") if ".venv" not in p.parts)


def test_the_scan_sees_the_package_and_recognises_writes(tmp_path):
    files = package_files()
    assert len(files) > 40 and ROOT / "harness" / "fileio.py" in files
    sample = tmp_path / "m.py"
    sample.write_text("from pathlib import Path\nimport os, numpy as np\n"
                      "Path('a').write_text('x')\nopen('b', 'w')\nopen('c')\nwith open('d', mode='ab') as f:\n"
                      "    f.write(b'x')\nnp.save('e', 1)\nos.replace('f', 'g')\n'h'.replace('i', 'j')\n")
    assert [n for n, _ in file_writes(sample)] == \
        ["Path('a').write_text", "open", "open", "f.write", "np.save", "os.replace"]


def test_no_file_write_outside_fileio():
    bad = []
    used = set()
    for path in package_files():
        rel = path.relative_to(ROOT).as_posix()
        if rel == "harness/fileio.py":
            continue
        for name, line in file_writes(path):
            if (rel, name) in ALLOWED:
                used.add((rel, name))
            else:
                bad.append(f"{rel}:{line}: {name}(...)")
    assert not bad, "file writes that bypass bsdfcheck.fileio (atomic writes):\n" + "\n".join(bad)
    assert used == set(ALLOWED), f"stale allow-list entries: {sorted(set(ALLOWED) - used)}"
