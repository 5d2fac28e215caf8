"""Alembic migrations of the results database (run programmatically by :func:`harness.db.upgrade`)."""
