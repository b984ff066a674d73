"""Thin front ends a person runs: the eai680 command and its subcommands."""
