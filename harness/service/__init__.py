"""The verification service: ``bsdfcheck serve`` (docs/service.md).

- :mod:`.app`: the FastAPI application (``create_app(db_url, config)``): REST API v1, the live
  dashboard, uploaded reports;
- :mod:`.auth`: project-scoped tokens (roles ``read``, ``write``, ``admin``; argon2 hashes);
- :mod:`.archive`: safe extraction of uploaded report archives;
- :mod:`.jobs`: plans run on the server (``POST /api/v1/jobs``) through :func:`bsdfcheck.runner.run_plan`,
  listed and cancelled;
- :mod:`.pages`: the dashboard pages, rendered from the database on each request;
- :mod:`.config`: ``serve.toml`` (limits, the adapters jobs may name);
- :mod:`.client`: the ``--upload`` client (standard library only);
- :mod:`.commands`: the ``serve``, ``token`` and ``project`` commands and the ``--upload`` output.

Importing this package imports nothing heavy; FastAPI, SQLAlchemy and argon2 are imported by the
functions that need them.
"""
