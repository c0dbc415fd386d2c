"""`--init-scale K`: the scene's placement ranges widened K times about their centres.

robosuite's tasks place their objects with `UniformRandomSampler`s (alone, or inside a
`SequentialCompositeSampler`), each with an x range, a y range and, for some, a rotation range.
Each range `[c - h, c + h]` becomes `[c - K h, c + K h]`; a range of zero width (a fixed object,
e.g. Tool Hang's stand) stays fixed, a scalar or free rotation stays as it is. Some tasks rebuild
their samplers at every model load (Can, Tool Hang), so the widening is re-applied after each
load, always from the ranges as robosuite built them.
"""

from __future__ import annotations

from typing import Any


def _samplers(root: Any) -> list[Any]:
    """The `UniformRandomSampler`s of a placement initializer."""
    from robosuite.utils.placement_samplers import SequentialCompositeSampler, UniformRandomSampler

    if isinstance(root, SequentialCompositeSampler):
        return [s for child in root.samplers.values() for s in _samplers(child)]
    return [root] if isinstance(root, UniformRandomSampler) else []


def _widen(bounds: Any, scale: float) -> Any:
    if bounds is None or not hasattr(bounds, "__len__") or len(bounds) != 2:
        return bounds
    lo, hi = float(bounds[0]), float(bounds[1])
    mid, half = (lo + hi) / 2.0, (hi - lo) / 2.0
    return [mid - scale * half, mid + scale * half]


class WidenedPlacement:
    """Keeps a robosuite env's placement ranges `scale` times their built width."""

    def __init__(self, env: Any, scale: float) -> None:
        self.env, self.scale = env, scale
        self._built: dict[int, tuple[Any, Any, Any, Any]] = {}
        """id(sampler) -> (sampler, x range, y range, rotation) as robosuite built it."""
        self._load_model = env._load_model
        env._load_model = self._load_and_widen
        self.apply()

    def _load_and_widen(self) -> None:
        self._load_model()
        self.apply()

    def apply(self) -> None:
        current = _samplers(getattr(self.env, "placement_initializer", None))
        self._built = {id(s): self._built.get(id(s)) or (s, s.x_range, s.y_range, s.rotation) for s in current}
        for s in current:
            _, x, y, rot = self._built[id(s)]
            s.x_range, s.y_range, s.rotation = _widen(x, self.scale), _widen(y, self.scale), _widen(rot, self.scale)

    def ranges(self) -> dict[str, dict[str, Any]]:
        """Sampler name -> its ranges now (for the run's record)."""
        return {
            s.name: {"x_range": s.x_range, "y_range": s.y_range, "rotation": s.rotation}
            for s in _samplers(getattr(self.env, "placement_initializer", None))
        }
