"""Subcommands of the `tnr-air` CLI, one module each."""
