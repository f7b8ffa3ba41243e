"""Error types that separate a user's bad input from a fault of the program.

The command line exits with status 2 and one line for an :class:`InputError` (the user can
fix it: a flag, a TOML file, a results folder, an output path) and with status 1, a short
message and a traceback written to a log file for anything else (a fault to report).
"""
from __future__ import annotations


class InputError(ValueError):
    """Bad input from the user; the message names what, the value and what is allowed.

    A ``ValueError`` so that library callers catching ``ValueError`` keep working.
    """


__all__ = ["InputError"]
