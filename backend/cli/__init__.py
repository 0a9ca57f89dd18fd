"""The ``helilab`` command: one entry point, one module per group of subcommands."""

from backend.cli.main import main

__all__ = ["main"]
