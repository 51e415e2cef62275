"""Errors that users see: each says what was wrong and what to do about it."""

import argparse


class EntlError(RuntimeError):
    """A user-facing error; the CLI prints its message on one line, without a traceback."""


def check_choice(name: str, value, valid) -> None:
    """Raise ``ValueError`` naming the valid values when ``value`` is not one of them."""
    valid = list(valid)
    if value not in valid:
        raise ValueError(f"unknown {name} {value!r}; valid: {', '.join(map(str, valid))}")


def _whole_number(text: str, low: int, said: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"must be {said}, got {value}")
    return value


def positive_int(text: str) -> int:
    """argparse type of a count or interval (threads, steps between logs, repeats): a whole number
    ≥ 1. argparse names the flag in the error: ``argument --threads: must be at least 1, got 0``."""
    return _whole_number(text, 1, "at least 1")


def non_negative_int(text: str) -> int:
    """argparse type of a cap where 0 means none (``--max-frames 0``: all): a whole number ≥ 0."""
    return _whole_number(text, 0, "0 or more")


def non_negative_float(text: str) -> float:
    """argparse type of a temperature or weight: a number ≥ 0."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"must be 0 or more, got {text}")
    return value


def positive_int_list(text: str) -> list[int]:
    """argparse type of comma-separated steps (``10,50,200``): whole numbers ≥ 1, sorted, no repeats."""
    parts = [p.strip() for p in text.split(",") if p.strip()]
    if not parts:
        raise argparse.ArgumentTypeError(f"expected comma-separated whole numbers, got {text!r}")
    values = set()
    for p in parts:
        try:
            values.add(positive_int(p))
        except argparse.ArgumentTypeError as exc:
            raise argparse.ArgumentTypeError(f"{exc} (in {text!r})") from None
    return sorted(values)
