"""Command-line value types: a bad value is one line on stderr and exit status 2, never a traceback.

`Parser` is the `argparse.ArgumentParser` of every `demolearn` (sub)command: its usage errors
(unknown choice, value of the wrong type, missing argument) print one line instead of the usage
block. The type functions check ranges where argparse reads the value, so nothing downstream
meets a negative worker count or seed.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from enum import Enum
from typing import NoReturn


class Parser(argparse.ArgumentParser):
    """ArgumentParser whose usage errors are one line: `PROG: error: MESSAGE (fix: see PROG --help)`."""

    def error(self, message: str) -> NoReturn:
        sys.stderr.write(f"{self.prog}: error: {message} (fix: see `{self.prog} --help`)\n")
        raise SystemExit(2)


def _int(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None


def _float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def int_at_least(low: int) -> Callable[[str], int]:
    """An int type function: `--workers 0` with `int_at_least(1)` is a usage error."""
    def parse(text: str) -> int:
        value = _int(text)
        if value < low:
            raise argparse.ArgumentTypeError(f"{value} is below {low}")
        return value
    parse.__name__ = f"integer >= {low}"
    return parse


def float_at_least(low: float, *, above: bool = False) -> Callable[[str], float]:
    """A float type function: finite, >= low (or > low with `above`)."""
    def parse(text: str) -> float:
        value = _float(text)
        if value < low or (above and value == low):
            raise argparse.ArgumentTypeError(f"{value:g} is not {'above' if above else 'at least'} {low:g}")
        return value
    parse.__name__ = "number"
    return parse


positive_int = int_at_least(1)
"""1, 2, ...: counts of demos, workers, episodes, steps."""
natural_int = int_at_least(0)
"""0, 1, ...: seeds (numpy's seed sequences refuse negative seeds) and optional counts."""
positive_float = float_at_least(0.0, above=True)
natural_float = float_at_least(0.0)


def values_of(enum: type[Enum]) -> list[str]:
    """`choices=` for an Enum of strings."""
    return [str(e.value) for e in enum]
