"""Alembic migrations of the results database (run programmatically by :func:`bsdfcheck.db.upgrade`)."""
