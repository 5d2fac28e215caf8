"""Initial schema: runs, checks, results.

Revision ID: 0001
Revises:
Create Date: 2026-12-13
"""

from __future__ import annotations

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    """Create the three tables."""
    op.create_table(
        "runs",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("created", sa.DateTime(timezone=True), nullable=False),
        sa.Column("commit", sa.String(64), nullable=True),
        sa.Column("branch", sa.String(255), nullable=True),
        sa.Column("machine", sa.String(255), nullable=True),
        sa.Column("harness_version", sa.String(32), nullable=True),
        sa.Column("plan_hash", sa.String(64), nullable=False),
        sa.Column("plan_name", sa.String(255), nullable=True),
        sa.Column("plan", sa.JSON, nullable=True),
        sa.Column("alpha", sa.Float, nullable=True),
        sa.Column("n_tests", sa.Integer, nullable=True),
        sa.Column("n_results", sa.Integer, nullable=False),
        sa.Column("passed", sa.Boolean, nullable=False),
        sa.Column("runtime_s", sa.Float, nullable=True),
        sa.Column("gate", sa.JSON, nullable=True),
    )
    op.create_index("ix_runs_branch_created", "runs", ["branch", "created"])
    op.create_table(
        "checks",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("identity", sa.String(64), nullable=False, unique=True),
        sa.Column("key", sa.Text, nullable=False),
        sa.Column("adapter", sa.Text, nullable=False),
        sa.Column("material", sa.Text, nullable=False),
        sa.Column("material_params", sa.JSON, nullable=True),
        sa.Column("theta_deg", sa.Float, nullable=False),
        sa.Column("phi_deg", sa.Float, nullable=False),
        sa.Column("check", sa.String(64), nullable=False),
        sa.Column("settings", sa.JSON, nullable=True),
    )
    op.create_index("ix_checks_key", "checks", ["key"])
    op.create_table(
        "results",
        sa.Column("id", sa.Integer, primary_key=True, autoincrement=True),
        sa.Column("run_id", sa.Integer, sa.ForeignKey("runs.id", ondelete="CASCADE"), nullable=False),
        sa.Column("check_id", sa.Integer, sa.ForeignKey("checks.id"), nullable=False),
        sa.Column("status", sa.String(16), nullable=False),
        sa.Column("passed", sa.Boolean, nullable=False),
        sa.Column("statistic", sa.Float, nullable=True),
        sa.Column("dof", sa.Integer, nullable=True),
        sa.Column("p_value", sa.Float, nullable=True),
        sa.Column("alpha", sa.Float, nullable=False),
        sa.Column("samples", sa.BigInteger, nullable=False),
        sa.Column("min_detectable_effect", sa.Float, nullable=True),
        sa.Column("runtime_s", sa.Float, nullable=True),
        sa.Column("seed", sa.BigInteger, nullable=True),
        sa.Column("reason", sa.Text, nullable=True),
        sa.Column("report_path", sa.Text, nullable=True),
        sa.Column("baseline_status", sa.String(32), nullable=True),
        sa.Column("retest", sa.JSON, nullable=True),
        sa.Column("details", sa.JSON, nullable=True),
    )
    op.create_index("ix_results_run", "results", ["run_id"])
    op.create_index("ix_results_check", "results", ["check_id"])


def downgrade() -> None:
    """Drop the three tables."""
    op.drop_table("results")
    op.drop_table("checks")
    op.drop_table("runs")
