"""Foundations every layer may use: exit codes, counting refusals, YAML in and out, progress."""
