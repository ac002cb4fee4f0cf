"""argparse `type=` parsers shared by the `mrcf` subcommands and `mrcf bench`."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


def floats(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from None


def ints(text: str) -> list[int]:
    try:
        return [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated integers, got {text!r}"
        ) from None


def names(text: str) -> list[str]:
    out = [x.strip() for x in text.split(",") if x.strip()]
    if not out:
        raise argparse.ArgumentTypeError(f"expected comma-separated names, got {text!r}")
    return out


def _checked(text: str, convert: Callable[[str], T], ok: Callable[[T], bool], expected: str) -> T:
    error = argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
    try:
        value = convert(text)
    except ValueError:
        raise error from None
    if ok(value):
        return value
    raise error


def positive_seconds(text: str) -> float:
    return _checked(text, float, lambda v: v > 0, "seconds > 0")


def rate(text: str) -> float:
    return _checked(text, float, lambda v: 0.0 <= v <= 1.0, "a rate in [0, 1]")
