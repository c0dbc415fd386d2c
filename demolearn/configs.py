"""Typed dataclass configs (JSON round trip, `--set key=value` overrides) and command-line value types.

Values given as strings on the command line are parsed by the field's declared type (int,
float, bool, str, Enum, tuples, Optional, nested dataclasses), so `--set train.lr=3e-4` and
`--set algo.head.kind=gaussian` are checked the same way a config file is.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
import types
import typing
from collections.abc import Callable
from enum import Enum
from typing import Any, NoReturn, TypeVar, Union

from demolearn.errors import DemolearnError

C = TypeVar("C")


def to_dict(obj: Any) -> Any:
    """A JSON-ready copy of a (nested) dataclass."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, Enum):
        return obj.value
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {str(k): to_dict(v) for k, v in obj.items()}
    return obj


def _json(text: str, where: str) -> Any:
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise DemolearnError(
            f"{text!r} is not valid JSON ({exc.msg} at column {exc.colno})",
            'quote it as JSON, e.g. ["a", "b"] or {"k": 1}, or give a comma list',
            key=where,
        ) from None


def _coerce(tp: Any, value: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        is_none = value is None or (isinstance(value, str) and value.lower() in ("none", "null"))
        if is_none and type(None) in args:
            return None
        members = [arg for arg in args if arg is not type(None)]
        for arg in members:
            try:
                return _coerce(arg, value, where)
            except DemolearnError:
                if len(members) == 1:
                    raise  # `X | None`: X's own reason
            except (ValueError, TypeError):
                pass
        raise DemolearnError(f"cannot read {value!r} as {tp}", "give a value of the field's type", key=where)
    if isinstance(tp, type) and dataclasses.is_dataclass(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise DemolearnError(f"expected a mapping for {tp.__name__}", "give a JSON object", key=where)
        return from_dict(tp, value, where)
    if isinstance(tp, type) and issubclass(tp, Enum):
        try:
            return tp(value)
        except ValueError:
            raise DemolearnError(
                f"{value!r} is not one of {[e.value for e in tp]}", "pick one of those", key=where
            ) from None
    if origin in (tuple, list):
        if isinstance(value, str):
            text = value.strip()
            value = _json(text, where) if text.startswith("[") else [v for v in text.split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            raise DemolearnError(
                f"expected a list, got {type(value).__name__}", "give a JSON list or a comma list", key=where
            )
        item = args[0] if args else Any
        seq = [_coerce(item, v, where) for v in value]
        return tuple(seq) if origin is tuple else seq
    if origin is dict:
        if isinstance(value, str):
            value = _json(value, where)
        if not isinstance(value, dict):
            raise DemolearnError(f"expected a mapping, got {type(value).__name__}", "give a JSON object", key=where)
        return dict(value)
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "1", "yes", "on", "false", "0", "no", "off"):
            return value.lower() in ("true", "1", "yes", "on")
        raise DemolearnError(f"cannot read {value!r} as a bool", "use true or false", key=where)
    if tp is int:
        return _int_value(value, where)
    if tp is float:
        try:
            number = float(value)
        except (TypeError, ValueError, OverflowError):
            raise DemolearnError(f"cannot read {value!r} as a number", "give a number", key=where) from None
        if not math.isfinite(number):
            raise DemolearnError(f"{value!r} is not a finite number", "give a finite number", key=where)
        return number
    if tp is str:
        return str(value)
    return value


INT_LIMIT = 2**63
"""Integers of configs lie in (-INT_LIMIT, INT_LIMIT): what numpy and torch hold as int64."""


def _int_value(value: Any, where: str) -> int:
    """An int from an int, an integral float (`3.0`, `1e3`) or their text; exact, finite and in int64 range."""
    if isinstance(value, bool):
        raise DemolearnError("expected an int, got a bool", "give an integer", key=where)
    number: int | None = None
    if isinstance(value, int):
        number = value
    elif isinstance(value, str) and value.strip().lstrip("+-").isdigit():
        number = int(value.strip())  # exact: not through float, which rounds past 2**53
    else:
        try:
            f = float(value)
        except (TypeError, ValueError, OverflowError):
            raise DemolearnError(f"cannot read {value!r} as an int", "give an integer", key=where) from None
        if not math.isfinite(f):
            raise DemolearnError(f"{value!r} is not a finite number", "give an integer", key=where)
        if f != int(f):
            raise DemolearnError(f"{value!r} is not an integer", "give an integer", key=where)
        if abs(f) > 2**53:
            raise DemolearnError(f"{value!r} is too large to read exactly", "write it as digits", key=where)
        number = int(f)
    if not -INT_LIMIT < number < INT_LIMIT:
        raise DemolearnError(f"{value!r} is out of range", "give an integer of magnitude below 2**63", key=where)
    return number


def from_dict(cls: type[C], data: dict[str, Any], where: str = "") -> C:
    """Build a dataclass from a dict, checking every key and value type."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    unknown = sorted(set(data) - names)
    if unknown:
        raise DemolearnError(
            f"unknown config key '{unknown[0]}' in {cls.__name__}",
            f"use one of {sorted(names)}",
            key=f"{where}{unknown[0]}",
        )
    kwargs = {k: _coerce(hints[k], v, f"{where}{k}") for k, v in data.items()}
    try:
        return cls(**kwargs)
    except ValueError as exc:
        raise DemolearnError(str(exc), "change that value", key=where.rstrip(".") or cls.__name__) from exc


def apply_override(obj: Any, dotted: str, value: Any, _above: str = "") -> Any:
    """A copy of `obj` with the field at `dotted` (e.g. `train.num_epochs`) set from `value`."""
    head, _, rest = dotted.partition(".")
    full = _above + dotted  # errors name the whole key given to --set
    if not dataclasses.is_dataclass(obj) or isinstance(obj, type):
        raise DemolearnError(f"'{full}' goes below a plain value", "check the key", key=full)
    names = {f.name for f in dataclasses.fields(obj)}
    if head not in names:
        raise DemolearnError(
            f"unknown config key '{head}' in {type(obj).__name__}", f"use one of {sorted(names)}", key=full
        )
    hints = typing.get_type_hints(type(obj))
    current = getattr(obj, head)
    new = apply_override(current, rest, value, f"{_above}{head}.") if rest else _coerce(hints[head], value, full)
    try:
        return dataclasses.replace(obj, **{head: new})
    except ValueError as exc:
        raise DemolearnError(str(exc), "change that value", key=full) from exc


def parse_overrides(pairs: list[str] | None) -> list[tuple[str, str]]:
    out = []
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise DemolearnError(f"--set '{pair}' is not key=value", "write e.g. --set train.num_epochs=2")
        out.append((key.strip(), value.strip()))
    return out


def merge_dict(base: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    """Recursive dict merge (presets are partial nested dicts)."""
    out = dict(base)
    for k, v in update.items():
        out[k] = merge_dict(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


# ---------------------------------------------------------------------- command-line value types
# A bad value is one line on stderr and exit status 2, never a traceback. `Parser` is the
# `argparse.ArgumentParser` of every `demolearn` (sub)command: its usage errors print one line
# instead of the usage block; the type functions check ranges where argparse reads the value.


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
