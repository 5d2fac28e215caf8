"""``bsdfcheck serve --config serve.toml``: limits and the adapters the server's jobs may run.

.. code-block:: toml

    [limits]
    max_request_bytes = 67108864     # a larger request is refused with 413
    max_archive_files = 5000         # members of an uploaded report archive
    max_archive_bytes = 268435456    # extracted size of an uploaded report archive
    max_job_samples = 100000000      # samples per check of a job

    [jobs]
    workers = 1                      # jobs run at once (threads of the server process)
    jobs = 1                         # --jobs of each job's run (worker processes)
    executor = "local"               # or "dask" (a LocalCluster per job) or "dask://HOST:PORT" (docs/distributed.md)

    [adapters]                       # name -> adapter spec; a job request names one, never a spec
    reference = "reference"
    mylib = "lib:/opt/renderer/libbsdf.so"

    [server]
    reports_dir = "reports"          # where uploaded reports are kept (relative to the config file)
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import BadInputError

MiB = 1 << 20


@dataclass(frozen=True)
class ServiceConfig:
    """The server's configuration (defaults: no file)."""

    max_request_bytes: int = 64 * MiB
    max_archive_files: int = 5000
    max_archive_bytes: int = 256 * MiB
    max_job_samples: int = 100_000_000
    job_workers: int = 1
    job_jobs: int = 1
    job_executor: str = "local"
    adapters: dict[str, str] = field(default_factory=lambda: {"reference": "reference"})
    reports_dir: Path = Path("bsdfcheck-reports")


_INTS = {("limits", "max_request_bytes"): "max_request_bytes", ("limits", "max_archive_files"): "max_archive_files",
         ("limits", "max_archive_bytes"): "max_archive_bytes", ("limits", "max_job_samples"): "max_job_samples",
         ("jobs", "workers"): "job_workers", ("jobs", "jobs"): "job_jobs"}


def config_from_dict(d: dict[str, Any], base: Path = Path(".")) -> ServiceConfig:
    """A :class:`ServiceConfig` from parsed TOML (``base``: the folder relative paths start from).

    Raises
    ------
    BadInputError
        An unknown section or key, or a value of the wrong type (exit 2; names ``serve.toml:section.key``).
    """
    kw: dict[str, Any] = {}
    known = {"limits", "jobs", "adapters", "server"}
    for section in d:
        if section not in known:
            raise BadInputError(f"serve.toml:{section}", section, f"one of {sorted(known)}")
    for sec in ("limits", "jobs"):
        for key, value in (d.get(sec) or {}).items():
            if (sec, key) == ("jobs", "executor"):
                from ..dask_executor import parse_executor

                try:
                    parse_executor(str(value))
                except BadInputError as exc:
                    raise BadInputError("serve.toml:jobs.executor", value, exc.allowed) from None
                kw["job_executor"] = str(value)
                continue
            name = _INTS.get((sec, key))
            if name is None:
                keys = sorted([k for s, k in _INTS if s == sec] + (["executor"] if sec == "jobs" else []))
                raise BadInputError(f"serve.toml:{sec}.{key}", key, f"one of {keys}")
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise BadInputError(f"serve.toml:{sec}.{key}", value, "an integer >= 1")
            kw[name] = value
    if "adapters" in d:
        adapters = d["adapters"]
        if not isinstance(adapters, dict) or not all(isinstance(v, str) and v for v in adapters.values()):
            raise BadInputError("serve.toml:adapters", adapters, "a table of name = \"adapter spec\"")
        kw["adapters"] = dict(adapters)
    for key, value in (d.get("server") or {}).items():
        if key != "reports_dir" or not isinstance(value, str):
            raise BadInputError(f"serve.toml:server.{key}", value, "reports_dir = \"a folder\"")
        kw["reports_dir"] = (base / value).resolve()
    return ServiceConfig(**kw)


def load_config(path: str | Path | None) -> ServiceConfig:
    """Read ``serve.toml`` (``None``: the defaults)."""
    if path is None:
        return ServiceConfig()
    p = Path(path)
    try:
        d = tomllib.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise BadInputError("--config", str(path), f"a readable TOML file ({exc.strerror})") from None
    except tomllib.TOMLDecodeError as exc:
        raise BadInputError("--config", str(path), f"valid TOML ({exc})") from None
    return config_from_dict(d, p.resolve().parent)
