"""The service's tables (bsdfcheck serve): projects, tokens, uploads, jobs; runs get a project.

Revision ID: 0002
Revises: 0001
Create Date: 2027-01-20
"""

from __future__ import annotations

import datetime as _dt

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    """Create projects (with the ``default`` project), tokens, uploads, jobs; add runs.project_id."""
    projects = op.create_table(
        "projects",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("name", sa.String(64), nullable=False, unique=True),
        sa.Column("public", sa.Boolean, nullable=False, server_default=sa.false()),
        sa.Column("created", sa.DateTime(timezone=True), nullable=False),
    )
    op.bulk_insert(projects, [{"name": "default", "public": False, "created": _dt.datetime.now(_dt.UTC)}])
    op.create_table(
        "tokens",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("project_id", sa.Integer, sa.ForeignKey("projects.id"), nullable=False),
        sa.Column("role", sa.String(16), nullable=False),
        sa.Column("prefix", sa.String(32), nullable=False, unique=True),
        sa.Column("hash", sa.Text, nullable=False),
        sa.Column("name", sa.String(255), nullable=True),
        sa.Column("created", sa.DateTime(timezone=True), nullable=False),
        sa.Column("revoked", sa.DateTime(timezone=True), nullable=True),
    )
    op.create_index("ix_tokens_project_id", "tokens", ["project_id"])
    with op.batch_alter_table("runs") as batch:
        batch.add_column(sa.Column("project_id", sa.Integer, nullable=True))
        batch.add_column(sa.Column("commit_message", sa.Text, nullable=True))
        batch.add_column(sa.Column("author", sa.String(255), nullable=True))
        batch.create_foreign_key("fk_runs_project_id", "projects", ["project_id"], ["id"])
        batch.create_index("ix_runs_project_id", ["project_id"])
    op.create_table(
        "uploads",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("project_id", sa.Integer, sa.ForeignKey("projects.id"), nullable=False),
        sa.Column("client_id", sa.String(128), nullable=False),
        sa.Column("body_sha256", sa.String(64), nullable=False),
        sa.Column("run_id", sa.Integer, sa.ForeignKey("runs.id", ondelete="CASCADE"), nullable=False),
        sa.Column("report_dir", sa.Text, nullable=True),
        sa.Column("created", sa.DateTime(timezone=True), nullable=False),
        sa.UniqueConstraint("project_id", "client_id", name="uq_uploads_project_client"),
    )
    op.create_index("ix_uploads_run_id", "uploads", ["run_id"])
    op.create_table(
        "jobs",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("project_id", sa.Integer, sa.ForeignKey("projects.id"), nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("request", sa.JSON, nullable=False),
        sa.Column("done", sa.Integer, nullable=False, server_default="0"),
        sa.Column("total", sa.Integer, nullable=True),
        sa.Column("run_id", sa.Integer, sa.ForeignKey("runs.id", ondelete="SET NULL"), nullable=True),
        sa.Column("error", sa.Text, nullable=True),
        sa.Column("created", sa.DateTime(timezone=True), nullable=False),
        sa.Column("started", sa.DateTime(timezone=True), nullable=True),
        sa.Column("finished", sa.DateTime(timezone=True), nullable=True),
    )
    op.create_index("ix_jobs_project_id", "jobs", ["project_id"])


def downgrade() -> None:
    """Drop the service's tables and the runs' project columns."""
    op.drop_table("jobs")
    op.drop_table("uploads")
    with op.batch_alter_table("runs") as batch:
        batch.drop_index("ix_runs_project_id")
        batch.drop_constraint("fk_runs_project_id", type_="foreignkey")
        batch.drop_column("author")
        batch.drop_column("commit_message")
        batch.drop_column("project_id")
    op.drop_table("tokens")
    op.drop_table("projects")
