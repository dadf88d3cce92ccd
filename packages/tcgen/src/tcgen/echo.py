"""Repeating a client's input in an error message, within a bound: the message must name what
was wrong, and must not send a 10 MB value back (or into a log)."""

from __future__ import annotations

from typing import Any

ECHO_LIMIT = 200  # characters of input an error message repeats


def echo(value: Any, limit: int = ECHO_LIMIT) -> str:
    """`repr(value)`, cut to `limit` characters with the full length said."""
    text = repr(value)
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... ({len(text)} characters)"
