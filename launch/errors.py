"""Errors the CLI turns into exit codes (kept apart from cli.py, which also runs as __main__)."""


class UsageError(Exception):
    """Bad input a person must fix; printed without a traceback, exit code 2."""
