"""bsdfcheck harness: domains, integration, statistics, checks, plans and the CLI."""

__version__ = "0.1.0"
