"""The one error helper of every input check (options, temporal options, problems, config).

Bad input raises :class:`ValueError` before anything is traced, with one message shape:
``"<argument>: expected <what>, received <value>"``.
"""
from __future__ import annotations


def invalid(name: str, expected, received) -> ValueError:
    """The :class:`ValueError` for argument ``name`` (to ``raise``)."""
    return ValueError(f"{name}: expected {expected}, received {received}")
