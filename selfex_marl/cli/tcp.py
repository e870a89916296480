"""Argument types of the commands that talk tcp across hosts (``run --listen``, ``unit``)."""

from __future__ import annotations

import argparse
import math

from selfex_marl.distributed.wire import parse_address


def address_argument(text: str) -> tuple[str, int]:
    """An argparse ``type``: ``HOST:PORT`` to connect to (an IPv6 host in brackets)."""
    try:
        return parse_address(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def listen_argument(text: str) -> tuple[str, int]:
    """An argparse ``type``: ``HOST:PORT`` to listen on (port 0: any free port)."""
    try:
        return parse_address(text, any_port=True)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def positive_seconds(text: str) -> float:
    """An argparse ``type``: a finite number of seconds > 0."""
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a number of seconds > 0, got {text!r}")
    return value
