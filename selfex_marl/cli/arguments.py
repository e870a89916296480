"""Argument types shared by the sub-commands."""

from __future__ import annotations

import argparse
import json


def positive_int(text: str) -> int:
    """An argparse ``type``: an int >= 1 (``--intervals``, ``--runs``, ...)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an int >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def json_object(text: str) -> dict:
    """An argparse ``type``: a JSON object (``--controller-config '{"coupling": 0.5}'``)."""
    try:
        value = json.loads(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"must be a JSON object, got {text!r}: {exc}") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object, got {type(value).__name__} {text!r}")
    return value
