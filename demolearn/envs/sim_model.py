"""The compiles of a robosuite env's sim: the text each one was compiled from, and the compiles a
reset or a state restore can skip.

robosuite compiles a new MuJoCo model at every hard reset and at every `reset_from_xml_string`
(0.1-0.25 s each, more than a short episode's steps). `SimModel` hooks two points of a robosuite
env: the last of its xml processors keeps the text the sim is compiled from (`model_xml`), and
its `_initialize_sim`, through which every compile goes, is wrapped to keep a copy of the model
as compiled. From these it tells `RobosuiteEnv`

- whether a reset must recompile (`hard_reset_needed`): only where something in the model can
  change, i.e. on tasks whose model load randomizes the scene itself (Lift's cube size,
  Transport's), found by comparing the xml of the first two hard resets, or where the sim holds
  a model loaded from a file's xml that is not the env's own scene;
- how to restore a recorded model xml (`restore`): the env's own text is not compiled again (the
  sim is reset as a fresh compile of it would be, `tests/envs/test_replay.py`); any other text
  is compiled by robosuite's `reset_from_xml_string` steps, minus two costs (`_load`).
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

from demolearn.envs.robosuite_setup import _model_arrays, relocate_model_xml


class SimModel:
    """The model bookkeeping of one robosuite env (`env`, a robosuite `MujocoEnv`)."""

    def __init__(self, env: Any) -> None:
        self.env = env
        self.saved_xml = self._compiled_text()
        """`model_xml`: the xml text this env's sim was last compiled from (`_capture_xml`)."""
        env._xml_processors.append(self._capture_xml)
        self.compiled: Any = None
        """The model as compiled from `saved_xml`, before robosuite's resets edited it (its
        placement of visual-only bodies, site colours): what `_reset_same_model` restores. None
        until this env compiles (robosuite's constructor reset the one it made)."""
        self._shipped_initialize_sim = env._initialize_sim
        env._initialize_sim = self._initialize_sim
        self.task_model = True
        """The sim holds this env's own task model (robosuite's, or its own xml reloaded)."""
        self.own_xml: str | None = None
        """The xml `model_xml` last gave of the task model."""
        self.scene_fixed: bool | None = None
        """Whether robosuite's model load builds the same scene every time (None: not known
        yet; the first two hard resets tell)."""
        self.hard_xml: str | None = None

    def hard_reset_needed(self) -> bool:
        """Whether the next reset must recompile the model (the module's docstring)."""
        return not (self.task_model and self.scene_fixed)

    def after_reset(self, hard: bool) -> None:
        """Note a reset of the env (a hard one compiled `saved_xml`)."""
        if hard:
            self.own_xml = None
            if self.scene_fixed is None:
                xml = self.saved_xml
                if self.hard_xml is None:
                    self.hard_xml = xml
                else:
                    self.scene_fixed = xml == self.hard_xml
                    self.hard_xml = None
        self.task_model = True

    def restore(self, model_xml: str) -> None:
        """Put the sim on the model of `model_xml`, reset deterministically.

        An xml that is the text the sim was compiled from is not compiled again: the sim is
        reset as a fresh compile of it would be (`_reset_same_model`)."""
        if model_xml == self.saved_xml and self.compiled is not None:
            self._reset_same_model()
        else:
            self._load(relocate_model_xml(model_xml))

    def model_xml(self) -> str:
        """The text the sim was compiled from (`RobosuiteEnv.model_xml`)."""
        xml = self.saved_xml
        if self.task_model:
            self.own_xml = xml
        return xml

    def _load(self, xml: str) -> None:
        """Rebuild the sim from `xml`: robosuite's `reset_from_xml_string`, minus two costs.

        robomimic's protocol (hard `reset()`, then `reset_from_xml_string`) compiled two MuJoCo
        models only to throw them away (the hard reset's robot and scene), and
        `reset_from_xml_string` starts with `close()`, whose `MjSim.free` runs a full
        `gc.collect()` (0.15 s in a process holding torch). In a profile of Lift generation
        the two took ~0.45 s per demo, more than its 49 physics steps. What remains is what
        robosuite does: the xml goes through the env's xml processors into a new sim, then a
        deterministic reset (no placement sampling, no initialization noise) sets up robots,
        references and observables. The old sim is dropped as robosuite's own hard reset drops
        it; one holding an offscreen GL context is freed explicitly, so that contexts never
        wait for the garbage collector.
        """
        own = xml == self.own_xml
        env = self.env
        env._destroy_viewer()
        if env.sim is not None and env.sim._render_context_offscreen is not None:
            env._destroy_sim()
        env.deterministic_reset = True
        try:
            env._initialize_sim(xml_string=xml)
            env.reset()
        finally:
            env.deterministic_reset = False
        self.task_model = own  # this env's own scene, saved and reloaded: soft resets may follow

    def _reset_same_model(self) -> None:
        """`_load`'s deterministic reset on the sim as it is, with the model's arrays that
        robosuite's resets edit put back as compiled: MuJoCo's data reset (`mj_resetData`) then
        leaves nothing of the old episode that a fresh compile of the same text would not
        (`tests/envs/test_replay.py`)."""
        env = self.env
        live, compiled = env.sim.model._model, self.compiled
        for name in _model_arrays():
            now, then = getattr(live, name), getattr(compiled, name)
            if not np.array_equal(now, then):
                now[...] = then
        env.deterministic_reset = True
        try:
            env.reset()
        finally:
            env.deterministic_reset = False

    def _capture_xml(self, xml: str) -> str:
        """The last of robosuite's xml processors: keeps the text the sim is compiled from."""
        self.saved_xml = xml
        return xml

    def _initialize_sim(self, xml_string: str | None = None) -> None:
        """robosuite's `_initialize_sim` (every compile of this env's sim goes through it), then
        a copy of the model as compiled (`compiled`)."""
        self._shipped_initialize_sim(xml_string)
        self.compiled = copy.copy(self.env.sim.model._model)

    def _compiled_text(self) -> str:
        """The text robosuite compiled the current sim from at construction (its processors
        over the model's MJCF, as `_initialize_sim` runs them)."""
        xml = self.env.model.get_xml()
        for processor in self.env._xml_processors:
            xml = processor(xml)
        return str(xml)
