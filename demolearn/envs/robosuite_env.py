"""The simulator boundary: a robosuite env described by robomimic's `env_args` JSON.

`envs/` is the robosuite boundary, and `RobosuiteEnv` its face: the other modules of `envs/` build
(`robosuite_setup`), compile (`sim_model`) and step (`fast_step`, `osc_kernel`) the robosuite env it
holds. Outside `envs/`, only the demonstrators of `demos/` read robosuite: the scripted ones
(`demos/scripted/`: the env and its sim through `RobosuiteEnv.env` / `.sim`, and robosuite's
`transform_utils`), the demo multiplier (`demos/multiply/`: its robot's controller, robosuite's
placement samplers) and teleoperation (`demos/teleop.py`: robosuite's input devices).

`RobosuiteEnv` returns observations under robomimic's names (`object` for robosuite's
`object-state`, images as uint8 HWC, upright), restores exact simulator states (the xml
protocol: reset, `reset_from_xml_string`, set the flattened state), and reports task success.
`object` is built in the layout its `env_args` names (`envs.object_layout`: robosuite 1.5's own
`object-state`, or the legacy order of robosuite <= 1.4).
"""

from __future__ import annotations

import copy
import os
import warnings
from typing import Any

import numpy as np

from demolearn.envs.faults import SimFault
from demolearn.envs.object_layout import (
    FIELDS,
    ObjectLayout,
    build_object,
    layout_of,
    object_fields,
)
from demolearn.envs.robosuite_setup import (
    _check_env_args,
    _no_robot_only_compile,
    _upgrade_controller_config,
    make_env_args,
    preload_torch_before_gl,
)
from demolearn.envs.sim_model import SimModel
from demolearn.envs.tasks import TaskSpec, get_task
from demolearn.errors import DemolearnError

Obs = dict[str, np.ndarray]


def stored_obs_keys(obs: Obs) -> tuple[str, ...]:
    """robomimic's stored keys: per-robot proprioception, `object`, and camera images."""
    return tuple(
        k
        for k in obs
        if (k.startswith("robot") and not k.endswith("proprio-state")) or k == "object" or k.endswith("_image")
    )


class SimulationError(RuntimeError):
    """The simulation became unstable: MuJoCo warned of a bad position, velocity, acceleration or
    control (and reset it), the state is not finite, robosuite raised one of its runtime errors
    (e.g. it could not place the objects at a reset), or the action was not finite. An episode
    that meets one fails; the run goes on."""


UNSTABLE_WARNINGS = ("mjWARN_BADQPOS", "mjWARN_BADQVEL", "mjWARN_BADQACC", "mjWARN_BADCTRL")
"""MuJoCo warnings that mean the simulation blew up (MuJoCo resets the state on the first three)."""

ROBOSUITE_STEP_ENV = "DEMOLEARN_ROBOSUITE_STEP"
"""Set to 1 to step every env through robosuite's own `env.step` (the reference the compiled
loop of `envs.fast_step` is tested against)."""


class RobosuiteEnv:
    """A robosuite task with robomimic's observation names and exact state restore."""

    def __init__(
        self,
        env_args: dict[str, Any],
        *,
        render_size: int | None = None,
        source: str = "env_args",
        torch_in_process: bool = True,
        fast_step: bool = True,
    ) -> None:
        """`torch_in_process=False` where this process never imports torch (rollout and generation
        workers): an env that renders then skips `preload_torch_before_gl`, whose import of
        torch's compiler stack is most of such a worker's start-up time and memory.

        `fast_step=True` steps through `envs.fast_step` (robosuite's step with the control
        substeps compiled; the same dynamics, tested against robosuite's own) where the env's
        controllers allow it, and says once why not where they do not; `False` (or the
        environment variable `DEMOLEARN_ROBOSUITE_STEP=1`) always steps through robosuite's
        `env.step`."""
        _check_env_args(env_args, source)
        self.env_args = copy.deepcopy(env_args)
        self.env_name: str = env_args["env_name"]
        kwargs = copy.deepcopy(env_args.get("env_kwargs", {}))
        _upgrade_controller_config(kwargs)
        kwargs.pop("env_name", None)
        self.cameras: tuple[str, ...] = tuple(kwargs["camera_names"]) if kwargs.get("use_camera_obs") else ()
        if isinstance(kwargs.get("camera_names"), str):
            self.cameras = (kwargs["camera_names"],) if kwargs.get("use_camera_obs") else ()
        self.render_size = render_size
        self._lazy_render = bool(render_size) and not kwargs.get("use_camera_obs")
        """Frames only on request (videos): the GL context is made at the first `render` of a sim,
        not by robosuite at every sim it builds (1.2 s per hard reset on a CPU renderer)."""
        if render_size:
            kwargs["has_offscreen_renderer"] = not self._lazy_render
        if (kwargs.get("has_offscreen_renderer") or render_size) and torch_in_process:
            preload_torch_before_gl()
        kwargs["ignore_done"] = True
        import robosuite

        if self.env_name not in robosuite.ALL_ENVIRONMENTS:
            raise DemolearnError(
                f"unknown robosuite env '{self.env_name}'",
                "use one of Lift, PickPlaceCan, NutAssemblySquare, TwoArmTransport, ToolHang",
                path=source,
                key="env_args/env_name",
            )
        render = env_args.get("render")
        self.reflections = bool(render.get("reflections", True)) if isinstance(render, dict) else True
        with _no_robot_only_compile():
            self.env = robosuite.make(self.env_name, **kwargs)
        self._model = SimModel(self.env)
        """What the sim was compiled from, and the compiles a reset or restore can skip."""
        self._apply_render_settings()
        self.action_dim: int = int(self.env.action_spec[0].shape[0])
        self.object_layout: ObjectLayout = layout_of(env_args, path=source)
        """The dataset's `object` layout (`envs.object_layout`): evaluation builds what training saw."""
        self._own_object = self.object_layout is ObjectLayout.ROBOSUITE_1_5 or self.env_name not in FIELDS
        self.object_keys: list[str] = (
            [f.name for f in object_fields(self.env_name, self.object_layout)]
            if not self._own_object
            else [
                name
                for name, o in self.env._observables.items()
                if o.modality == "object" and o.is_enabled() and o.is_active()
            ]
        )
        """robosuite observables concatenated, in this order, into the `object` vector."""
        self._obs: Obs | None = None
        self._t = 0
        """Steps since the last reset."""
        self._fault = SimFault.from_environ()
        """The test-only fault of `FAULT_ENV` (`envs.faults`), until it strikes."""
        import mujoco

        self._unstable = [int(getattr(mujoco.mjtWarning, w)) for w in UNSTABLE_WARNINGS]
        self._stepper = self._fast_stepper(fast_step and os.environ.get(ROBOSUITE_STEP_ENV) != "1", source)
        """`envs.fast_step.FastStepper` for this env, or None: robosuite's own `env.step`."""

    def _fast_stepper(self, wanted: bool, source: str) -> Any:
        if not wanted:
            return None
        from demolearn.envs.fast_step import FastStepper, fast_step_support

        reason = fast_step_support(self.env)
        if reason is None:
            return FastStepper(self.env)
        # the same message from this line is shown once per process (Python's default filter)
        warnings.warn(
            f"{self.env_name} steps through robosuite's own env.step (slower): the "
            f"compiled control loop does not cover {reason}",
            RuntimeWarning,
            stacklevel=2,
        )
        return None

    @property
    def fast_step(self) -> bool:
        """Whether this env steps through the compiled control loop (`envs.fast_step`)."""
        return self._stepper is not None

    # ------------------------------------------------------------------ construction helpers
    @classmethod
    def for_task(
        cls,
        task: str,
        *,
        cameras: tuple[str, ...] | None = None,
        image_size: int | None = None,
        render_size: int | None = None,
    ) -> RobosuiteEnv:
        return cls(make_env_args(task, cameras=cameras, image_size=image_size), render_size=render_size)

    @property
    def sim(self) -> Any:
        return self.env.sim

    @property
    def task(self) -> TaskSpec:
        return get_task(self.env_name)

    # ------------------------------------------------------------------ observations
    def _convert(self, raw: dict[str, Any]) -> Obs:
        obs: Obs = {}
        for key, value in raw.items():
            if key.endswith("_image"):
                obs[key] = np.ascontiguousarray(np.asarray(value)[::-1])  # OpenGL origin is bottom-left
            elif key == "object-state":
                obs["object"] = (
                    np.asarray(value, dtype=np.float64)
                    if self._own_object
                    else build_object(self.env_name, self.object_layout, raw)
                )
            else:
                obs[key] = np.asarray(value, dtype=np.float64)
        for i, robot in enumerate(self.env.robots):  # for the paper's "+EEF vel" observation study
            velocity = np.asarray(robot._hand_total_velocity["right"], dtype=np.float64)  # what
            obs[f"robot{i}_eef_vel_lin"] = velocity[:3]  # robosuite's _hand_vel and _hand_ang_vel
            obs[f"robot{i}_eef_vel_ang"] = velocity[3:]  # slice
        return obs

    def get_observation(self) -> Obs:
        return self._convert(self._fresh_observations())

    def _fresh_observations(self) -> dict[str, Any]:
        """robosuite's observations of the current sim state, with a consistent sensor cache.

        Some sensors read values that later sensors write to robosuite's cache: PickPlace's
        `Can_to_robot0_eef_pos` reads `Can_pos` / `Can_quat`, which are updated after it. While
        stepping, the cache is refreshed as the physics steps (it matches the current pose to
        1e-4), but after a reset it is empty (the object-to-gripper pose reads zeros) and after a
        state restore it holds the previous state's object pose. One pass over the non-image sensors fills it; the
        forced pass then reads the current state everywhere (and renders once).
        """
        env = self.env
        for observable in env._observables.values():
            if observable.modality != "image":
                observable.update(timestep=env.model_timestep, obs_cache=env._obs_cache, force=True)
        return env._get_observations(force_update=True)

    # ------------------------------------------------------------------ episode
    def seed(self, seed: int) -> None:
        """Reseed the initial-state sampler in place (robosuite's placement samplers share it)."""
        self.env.rng.bit_generator.state = np.random.default_rng(seed).bit_generator.state

    def _apply_render_settings(self) -> bool:
        """Apply `env_args["render"]` to the current model (robosuite rebuilds it on every reset)."""
        if self.reflections:
            return False
        self.env.sim.model._model.mat_reflectance[:] = 0.0
        return True

    def reset(self, hard: bool | None = None) -> Obs:
        """A new episode: robosuite's reset (its placement samplers resample the scene, its
        robots their initial noise).

        The model is recompiled (robosuite's hard reset, 0.1-0.25 s, more than a short
        episode's steps) only where something in it can change (`envs.sim_model`): on tasks
        whose model load randomizes the scene itself (Lift's cube size, Transport's), found by
        comparing the xml of the first two hard resets; where the sim holds a model loaded from
        a file's xml that is not this env's own scene (`reset_to`); or when `hard=True`. Otherwise
        robosuite's soft reset resets the compiled model, and its placement samplers resample
        the scene as after a hard reset (`tests/envs/test_resets.py`: the same distribution
        of initial poses over 500 resets each)."""
        from robosuite.utils.errors import RandomizationError
        from robosuite.utils.errors import SimulationError as RobosuiteSimulationError

        if hard is None:
            hard = self._model.hard_reset_needed()
        self.env.hard_reset = hard
        try:
            with _no_robot_only_compile():
                self.env.reset()
        except (RandomizationError, RobosuiteSimulationError) as exc:
            raise SimulationError(f"reset failed ({type(exc).__name__}: {exc})") from exc
        finally:
            self.env.hard_reset = True
        self._model.after_reset(hard)
        self._t = 0
        self._fault_at(None)
        self._check_stable(None, "reset")
        self._apply_render_settings()
        self._obs = self.get_observation()  # consistent sensors; frames rendered with the settings
        return self._obs

    def reset_to(self, state: np.ndarray, model_xml: str | None = None) -> Obs:
        """Restore a recorded state exactly (robosuite's xml protocol when `model_xml` is given).

        An xml that is the text the sim was compiled from is not compiled again: the sim is
        reset as a fresh compile of it would be (`envs.sim_model`)."""
        if model_xml is not None:
            self._model.restore(model_xml)
            self.env.sim.reset()
        self._apply_render_settings()
        self.env.sim.set_state_from_flattened(np.asarray(state, dtype=np.float64))
        self.env.sim.forward()
        self._t = 0
        self._obs = self.get_observation()
        return self._obs

    def step(self, action: np.ndarray) -> tuple[Obs, float, bool, dict[str, Any]]:
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (self.action_dim,):
            raise DemolearnError(
                f"action has shape {action.shape}, the env '{self.env_name}' takes ({self.action_dim},)",
                "train on a dataset of this task",
            )
        if not np.isfinite(action).all():
            raise SimulationError(f"non-finite action {action.tolist()}")
        self._fault_at(self._t)
        self._t += 1
        before = self._warnings()
        from robosuite.utils.errors import SimulationError as RobosuiteSimulationError

        try:
            raw, _, _, info = (
                self._stepper.step(action, reward=False) if self._stepper is not None else self.env.step(action)
            )  # the reward returned is the success
        except RobosuiteSimulationError as exc:
            raise SimulationError(f"robosuite: {exc}") from exc
        self._check_stable(before, f"step {self._t - 1}")
        self._obs = self._convert(raw)
        success = self.is_success()
        return self._obs, float(success), success, info

    def _warnings(self) -> list[int]:
        data = self.env.sim.data._data
        return [int(data.warning[w].number) for w in self._unstable]

    def _check_stable(self, before: list[int] | None, where: str) -> None:
        """Raise `SimulationError` if MuJoCo warned of instability since the counts `before` (None:
        do not look), or the state is not finite.

        Counts are compared for change, not growth: MuJoCo's reset of an unstable state clears
        them before counting the warning that caused it.
        """
        if before is not None and (after := self._warnings()) != before:
            bad = [
                name.removeprefix("mjWARN_")
                for name, b, a in zip(UNSTABLE_WARNINGS, before, after, strict=True)
                if a != b
            ]
            raise SimulationError(f"MuJoCo reported an unstable simulation ({', '.join(bad)}) at {where} and reset it")
        data = self.env.sim.data
        if not (np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()):
            raise SimulationError(f"the simulator state is not finite at {where}")

    def _fault_at(self, at: int | None) -> None:
        """The test-only fault of `FAULT_ENV` (`envs.faults`), once, if it is due `at` this step
        of the episode (None: the end of a reset)."""
        if self._fault is not None and self._fault.at == at:
            fault, self._fault = self._fault, None
            fault.strike(self.env.sim)

    def dense_reward(self) -> float:
        """robosuite's shaped reward for the current state (kept beside MG's sparse reward)."""
        shaping = self.env.reward_shaping
        self.env.reward_shaping = True
        try:
            return float(self.env.reward(None))
        finally:
            self.env.reward_shaping = shaping

    def is_success(self) -> bool:
        return bool(self.env._check_success())

    def get_state(self) -> np.ndarray:
        return np.asarray(self.env.sim.get_state().flatten(), dtype=np.float64)

    def model_xml(self) -> str:
        """The xml of this env's current model: the text its sim was compiled from (robosuite's
        MJCF after the env's xml processors, the `model_file` robomimic's protocol reloads).

        Compiling this text again gives a model equal to the sim's, array for array, so a state
        recorded in the sim replays exactly from the file without the reload robosuite's saved
        xml needed (`mj_saveLastXML` prints a compiled model, whose recompile differs in the
        last digits of masses and inertias; it is also one per process, not per env)."""
        return self._model.model_xml()

    def render(self, camera: str = "agentview", size: int | None = None) -> np.ndarray:
        """An offscreen frame, uint8 HWC, upright."""
        side = size or self.render_size or 256
        sim = self.env.sim
        if sim._render_context_offscreen is None and self._lazy_render:
            # what robosuite's _initialize_sim does for an offscreen renderer, made on demand
            from robosuite.utils.binding_utils import MjRenderContextOffscreen

            context = MjRenderContextOffscreen(sim, device_id=self.env.render_gpu_device_id)
            context.vopt.geomgroup[0] = 1 if self.env.render_collision_mesh else 0
            context.vopt.geomgroup[1] = 1 if self.env.render_visual_mesh else 0
        frame = sim.render(camera_name=camera, height=side, width=side)
        return np.ascontiguousarray(frame[::-1])

    def close(self) -> None:
        self.env.close()
