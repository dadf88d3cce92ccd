"""Subcommands of the `tcgen` CLI, one module each."""
