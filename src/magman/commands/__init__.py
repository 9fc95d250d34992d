"""Subcommands of the ``magman`` CLI, one module per concept (see :mod:`magman.cli`)."""
