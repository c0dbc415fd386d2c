"""The `object` observation's layout: which robosuite made it, and how to convert between them.

robomimic stores robosuite's `object-state` observable as `obs/object`. Its field order (and one
sign) changed in robosuite 1.5, read from robosuite's sources (`environments/manipulation/*.py`,
the object sensors and the order they are registered in):

| env | robosuite <= 1.4 (`legacy`) | robosuite 1.5 (`robosuite_1_5`) |
|---|---|---|
| Lift | cube pos, quat, gripper_to_cube_pos = eef - cube | same order, gripper_to_cube_pos = cube - eef |
| PickPlaceCan, NutAssemblySquare | obj pos, quat, obj_to_eef pos, quat | obj_to_eef pos, quat, obj pos, quat |
| ToolHang | per object (base, frame, tool): pos, quat, to_eef pos, quat; 2 flags | per object: to_eef pos, quat, pos, quat; 2 flags |
| TwoArmTransport | 8 pose fields, 4 gripperX_to_*, 2 flags | 8 pose fields, 2 flags, 4 gripperX_to_* |

The paper's datasets were made with robosuite 1.2 (legacy). A dataset's layout is read from its
`env_args`: demolearn's explicit `object_layout` field when present, else `env_version` (< 1.5
or missing: legacy). The `robosuite_1_5` layout is robosuite 1.5's own `object-state`, exactly
what robomimic's extraction writes today; the legacy one is rebuilt from the named observables.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np

from demolearn.errors import DemolearnError

LAYOUT_FIELD = "object_layout"
"""The explicit field in `env_args` that names a dataset's layout (demolearn writes it)."""


class ObjectLayout(str, Enum):
    """Field order (and signs) of the `object` observation."""

    LEGACY = "legacy"
    """robosuite 1.2-1.4: the paper's original datasets."""
    ROBOSUITE_1_5 = "robosuite_1_5"
    """robosuite 1.5's own `object-state`."""


def parse_layout(text: str, *, key: str = "--to", path: object = None) -> ObjectLayout:
    try:
        return ObjectLayout(text)
    except ValueError:
        raise DemolearnError(
            f"unknown object layout {text!r}",
            f"use one of {', '.join(m.value for m in ObjectLayout)}",
            path=path,
            key=key,
        ) from None


def _version(text: object) -> tuple[int, ...] | None:
    match = re.match(r"^\s*(\d+)\.(\d+)", str(text)) if text is not None else None
    return (int(match.group(1)), int(match.group(2))) if match else None


def layout_of(env_args: dict[str, Any] | None, *, path: object = None) -> ObjectLayout:
    """A dataset's layout: the explicit field, else from `env_version` (< 1.5 or missing: legacy)."""
    if not env_args:
        return ObjectLayout.LEGACY
    explicit = env_args.get(LAYOUT_FIELD)
    if explicit is not None:
        return parse_layout(str(explicit), key=f"data/env_args/{LAYOUT_FIELD}", path=path)
    version = _version(env_args.get("env_version"))
    return ObjectLayout.ROBOSUITE_1_5 if version is not None and version >= (1, 5) else ObjectLayout.LEGACY


def with_layout(env_args: dict[str, Any], layout: ObjectLayout | None = None) -> dict[str, Any]:
    """A copy of `env_args` with its layout (given, or as read from it) recorded explicitly."""
    out = dict(env_args)
    out[LAYOUT_FIELD] = (layout or layout_of(env_args)).value
    return out


# --------------------------------------------------------------------------------- the fields
_FLAGS = frozenset({"payload_in_target_bin", "trash_in_trash_bin", "frame_is_assembled", "tool_on_frame"})


def _pose(obj: str) -> tuple[str, ...]:
    return (f"{obj}_pos", f"{obj}_quat")


def _to_eef(obj: str) -> tuple[str, ...]:
    return (f"{obj}_to_robot0_eef_pos", f"{obj}_to_robot0_eef_quat")


_TRANSPORT_POSES = (
    "payload_pos",
    "payload_quat",
    "trash_pos",
    "trash_quat",
    "lid_handle_pos",
    "lid_handle_quat",
    "target_bin_pos",
    "trash_bin_pos",
)
_TRANSPORT_EGO = ("gripper0_to_payload", "gripper0_to_lid_handle", "gripper1_to_payload", "gripper1_to_trash")
_TRANSPORT_FLAGS = ("payload_in_target_bin", "trash_in_trash_bin")
_TOOL_HANG = ("base", "frame", "tool")

FIELDS: dict[str, dict[ObjectLayout, tuple[str, ...]]] = {
    "Lift": {
        ObjectLayout.LEGACY: ("cube_pos", "cube_quat", "-gripper_to_cube_pos"),
        ObjectLayout.ROBOSUITE_1_5: ("cube_pos", "cube_quat", "gripper_to_cube_pos"),
    },
    "PickPlaceCan": {
        ObjectLayout.LEGACY: _pose("Can") + _to_eef("Can"),
        ObjectLayout.ROBOSUITE_1_5: _to_eef("Can") + _pose("Can"),
    },
    "NutAssemblySquare": {
        ObjectLayout.LEGACY: _pose("SquareNut") + _to_eef("SquareNut"),
        ObjectLayout.ROBOSUITE_1_5: _to_eef("SquareNut") + _pose("SquareNut"),
    },
    "ToolHang": {
        ObjectLayout.LEGACY: sum((_pose(o) + _to_eef(o) for o in _TOOL_HANG), ())
        + ("frame_is_assembled", "tool_on_frame"),
        ObjectLayout.ROBOSUITE_1_5: sum((_to_eef(o) + _pose(o) for o in _TOOL_HANG), ())
        + ("frame_is_assembled", "tool_on_frame"),
    },
    "TwoArmTransport": {
        ObjectLayout.LEGACY: _TRANSPORT_POSES + _TRANSPORT_EGO + _TRANSPORT_FLAGS,
        ObjectLayout.ROBOSUITE_1_5: _TRANSPORT_POSES + _TRANSPORT_FLAGS + _TRANSPORT_EGO,
    },
}
"""Per env, per layout: robosuite's object observables in `object` order; `-name` is stored negated
(relative to robosuite 1.5's value of that observable)."""


@dataclass(frozen=True)
class ObjectField:
    name: str
    """robosuite 1.5's observable name."""
    size: int
    sign: float
    """+1, or -1 where this layout stores the negation of robosuite 1.5's value."""


def field_size(name: str) -> int:
    if name in _FLAGS:
        return 1
    return 4 if name.endswith("_quat") else 3


def object_fields(env_name: str, layout: ObjectLayout) -> list[ObjectField]:
    """The fields of `object` for one env in one layout, in order."""
    if env_name not in FIELDS:
        raise DemolearnError(
            f"env '{env_name}' has no known object layout", f"use one of {', '.join(FIELDS)}", key="env_args/env_name"
        )
    out = []
    for entry in FIELDS[env_name][layout]:
        name = entry.lstrip("-")
        out.append(ObjectField(name, field_size(name), -1.0 if entry.startswith("-") else 1.0))
    return out


def object_dim(env_name: str) -> int:
    return sum(f.size for f in object_fields(env_name, ObjectLayout.ROBOSUITE_1_5))


def build_object(env_name: str, layout: ObjectLayout, observables: dict[str, Any]) -> np.ndarray:
    """The `object` vector in `layout` from robosuite's named observables (robosuite 1.5 values)."""
    return np.concatenate(
        [
            f.sign * np.asarray(observables[f.name], dtype=np.float64).reshape(-1)
            for f in object_fields(env_name, layout)
        ]
    )


def conversion(env_name: str, src: ObjectLayout, dst: ObjectLayout) -> tuple[np.ndarray, np.ndarray]:
    """(index, sign) with `dst = src[..., index] * sign` for `object` arrays of this env."""
    offsets: dict[str, tuple[int, int, float]] = {}
    start = 0
    for f in object_fields(env_name, src):
        offsets[f.name] = (start, f.size, f.sign)
        start += f.size
    index: list[int] = []
    sign: list[float] = []
    for f in object_fields(env_name, dst):
        begin, size, src_sign = offsets[f.name]
        index += range(begin, begin + size)
        sign += [f.sign * src_sign] * size
    return np.asarray(index, dtype=np.int64), np.asarray(sign, dtype=np.float64)


def convert_object(values: np.ndarray, env_name: str, src: ObjectLayout, dst: ObjectLayout) -> np.ndarray:
    """`object` observations (..., D) from layout `src` to layout `dst` (same dtype)."""
    index, sign = conversion(env_name, src, dst)
    if values.shape[-1] != len(index):
        raise DemolearnError(
            f"object observations are {values.shape[-1]}-dim but {env_name}'s are {len(index)}",
            "convert a file of this task",
            key="obs/object",
        )
    return (values[..., index] * sign).astype(values.dtype, copy=False)
