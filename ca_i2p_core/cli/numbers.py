"""argparse types for numeric options: a value that is not a finite number in its range is refused by the
parser ("argument --rate: 'nan': expected a finite number > 0", exit 2), never later as a traceback."""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable


def _number(kind: type, minimum: float, inclusive: bool) -> Callable[[str], float | int]:
    expected = f"{'an integer' if kind is int else 'a finite number'} {'>=' if inclusive else '>'} {minimum:g}"

    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: expected {expected}") from None
        if not math.isfinite(value) or value < minimum or (value == minimum and not inclusive):
            raise argparse.ArgumentTypeError(f"{text!r}: expected {expected}")
        return value

    parse.__name__ = kind.__name__  # argparse names the type in its own messages
    return parse


positive_int = _number(int, 0, inclusive=False)
count = _number(int, 0, inclusive=True)  # >= 0 (0 often means "all" or "never")
positive_float = _number(float, 0.0, inclusive=False)
non_negative_float = _number(float, 0.0, inclusive=True)
