"""robosuite's `env.step`, with the control substeps after the first run as one compiled loop.

robosuite 1.5.2 steps a policy action as 25 substeps (control at 20 Hz, physics at 500 Hz). At
each one, Python runs `mj_step1`, every robot's `control()` (the composite controller's origin
update, the OSC's reference / Jacobian / mass-matrix update, the operational-space torques, the
gripper's command, the clip to the actuator range), `mj_step2`, and every observable's update.
The physics is a fifth of the time; the Python around it is the rest.

What changes within a policy step and what does not:
- the goals (OSC goal pose, gripper command) are set at the first substep (`policy_step=True`)
  and held for the other 24;
- the gripper's command and its clip are functions of the goal only, so the actuator values it
  wrote at the first substep stay what robosuite would write again;
- an observable samples at most once per sampling period (at the first substep after its
  timer wraps), so the other substeps only advance its timer.

So the first substep is robosuite's own code, unchanged (goals, proprioceptive buffers,
observable updates), and substeps 2..25 run here: `mj_step1`, the OSC law of
`OperationalSpaceController.run_controller` for every arm (the same operations in the same
order, robosuite's own compiled `opspace_matrices` / `nullspace_torques` / `orientation_error`),
the clip into `ctrl`, `mj_step2`, all in one numba function that calls MuJoCo's C API
directly. The observables' timers advance by the same float additions robosuite makes; a
substep at which one would sample runs robosuite's own observable update. The reward, the done
flag and the observations are robosuite's own `_post_action` / `_get_observations`.

`fast_step_support(env)` says why an env cannot take this path (another controller type, an
interpolator, full physics instead of `lite_physics`, a viewer); such an env steps through
robosuite's `env.step`. `tests/envs/test_fast_step.py` holds the path to robosuite's own step on
every task: states within 1e-8 over 50 steps, rewards and success identical.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from demolearn.envs.osc_kernel import substeps


def fast_step_support(env: Any) -> str | None:
    """None if `env` (a robosuite env) can take the compiled path, else why not, in words."""
    if not getattr(env, "lite_physics", False):
        return "lite_physics is off (robosuite <= 1.4's full forward at every substep)"
    if getattr(env, "viewer", None) is not None or getattr(env, "has_renderer", False):
        return "an on-screen viewer is attached"
    from robosuite.environments.base import MujocoEnv

    if type(env)._post_action is not MujocoEnv._post_action:
        return f"{type(env).__name__} overrides _post_action"
    from robosuite.controllers.composite.composite_controller import CompositeController
    from robosuite.controllers.parts.arm.osc import OperationalSpaceController
    from robosuite.controllers.parts.gripper.simple_grip import SimpleGripController

    for robot in env.robots:
        cc = robot.composite_controller
        if type(cc) is not CompositeController:
            return f"composite controller {type(cc).__name__} (only BASIC)"
        if type(robot).__name__ != "FixedBaseRobot":
            return f"robot class {type(robot).__name__} (only fixed-base arms)"
        for part, ctl in cc.part_controllers.items():
            if not robot._enabled_parts.get(part, False):
                continue
            if part in cc.grippers:
                if type(ctl) is not SimpleGripController or ctl.interpolator is not None:
                    return f"gripper controller {type(ctl).__name__} with an interpolator or not GRIP"
                continue
            if part not in cc.arms:
                return f"part '{part}' is neither an arm nor a gripper"
            if type(ctl) is not OperationalSpaceController:
                return f"arm controller {type(ctl).__name__} (only OSC_POSE / OSC_POSITION)"
            if ctl.interpolator_pos is not None or ctl.interpolator_ori is not None:
                return "an OSC interpolator is set"
            if not ctl.lite_physics or ctl.num_ref_sites != 1:
                return "an OSC with full physics or several reference sites"
    return None


@dataclass
class _Arm:
    controller: Any
    robot: Any
    part: str


class FastStepper:
    """Steps one robosuite env as its `step` does, substeps 2.. compiled (module docstring)."""

    def __init__(self, env: Any) -> None:
        self.env = env
        self._bound: tuple[int, ...] | None = None

    # ------------------------------------------------------------------ binding to a sim
    def _bind(self) -> None:
        """(Re)build the index and gain arrays for the env's current sim and controllers
        (robosuite rebuilds both on a hard reset)."""
        env = self.env
        sim = env.sim
        arms: list[_Arm] = []
        for robot in env.robots:
            cc = robot.composite_controller
            for part, ctl in cc.part_controllers.items():
                if robot._enabled_parts.get(part, False) and part in cc.arms:
                    arms.append(_Arm(ctl, robot, part))
        self._arms = arms
        nv = sim.model.nv
        nmax = max(len(a.controller.qvel_index) for a in arms)
        n = len(arms)
        self._arms_int = np.zeros((n, 5), dtype=np.int64)
        self._qvel_idx = np.zeros((n, nmax), dtype=np.int64)
        self._qpos_idx = np.zeros((n, nmax), dtype=np.int64)
        self._act_idx = np.zeros((n, nmax), dtype=np.int64)
        self._act_low = np.zeros((n, nmax))
        self._act_high = np.zeros((n, nmax))
        for k, a in enumerate(arms):
            c = a.controller
            nj = len(c.qvel_index)
            act = np.asarray(a.robot._ref_actuators_indexes_dict[a.part], dtype=np.int64)
            if len(act) != nj or len(c.qpos_index) != nj:
                raise RuntimeError("actuators and joints of an arm differ in number")
            self._arms_int[k] = (
                sim.model.site_name2id(c.ref_name),
                sim.model.site_name2id(f"{c.naming_prefix}{c.part_name}_center"),
                int(bool(c.uncoupling)),
                int(c.input_ref_frame == "base"),
                nj,
            )
            self._qvel_idx[k, :nj] = c.qvel_index
            self._qpos_idx[k, :nj] = c.qpos_index
            self._act_idx[k, :nj] = act
            self._act_low[k, :nj] = sim.model.actuator_ctrlrange[act, 0]
            self._act_high[k, :nj] = sim.model.actuator_ctrlrange[act, 1]
        self._full_m = np.zeros((nv, nv))
        self._jac = [np.zeros((3, nv)) for _ in range(4)]
        self._out_ref = np.zeros((n, 4, 3))
        self._out_ori = np.zeros((n, 2, 3, 3))
        self._out_jfull = np.zeros((n, 6, nmax))
        self._out_mass = np.zeros((n, nmax, nmax))
        self._out_torques = np.zeros((n, nmax))
        self._out_joint = np.zeros((n, 2, nmax))
        self._kp = np.zeros((n, 6))
        self._kd = np.zeros((n, 6))
        self._goal_pos = np.zeros((n, 3))
        self._goal_ori = np.zeros((n, 3, 3))
        self._initial = np.zeros((n, nmax))
        self._nmax = nmax
        self._bound = self._key()

    def _key(self) -> tuple[int, ...]:
        env = self.env
        return (
            id(env.sim),
            id(env.sim.model._model),
            id(env.sim.data._data),
            *(id(ctl) for r in env.robots for ctl in r.composite_controller.part_controllers.values()),
        )

    # ------------------------------------------------------------------ the step
    def step(self, action: np.ndarray, reward: bool = True) -> tuple[dict[str, Any], float, bool, dict[str, Any]]:
        """robosuite's `MujocoEnv.step(action)`, to the same result (module docstring).

        `reward=False` skips robosuite's reward (returned as 0.0) for a caller that does not
        read it and checks success itself: `MujocoEnv._post_action` is the reward and the
        horizon's done flag on these tasks (only Wipe overrides it; refused by `_bind`)."""
        env = self.env
        if env.done:
            raise ValueError("executing action in terminated episode")
        if self._bound != self._key():
            self._bind()
        if len(action) != env.action_dim:
            raise ValueError(
                f"environment got invalid action dimension -- expected {env.action_dim}, got {len(action)}"
            )
        env.timestep += 1
        sim = env.sim
        n_sub = int(env.control_timestep / env.model_timestep)
        # substep 1: robosuite's goals and gripper commands, the arms' torques compiled, then
        # robosuite's proprioceptive buffers (FixedBaseRobot.control with policy_step=True).
        # The torques are computed from the state after `mj_step1`, which is what robosuite's
        # controllers read when they refresh (`new_update`), as they do after every substep.
        sim.step1()
        if all(a.controller.new_update for a in self._arms):
            # the arms' `Controller.update` compiled; their `set_goal` then finds it done
            self._run(1, first_step1=False, last_step2=False, refs_only=True)
            self._write_back(fresh=False)
            robot_actions = self._set_goals(action)
            self._load_goals()
            self._run(1, first_step1=False, last_step2=False)
            self._write_back()
            for robot, robot_action in zip(env.robots, robot_actions, strict=True):
                _push_proprioception(robot, robot_action)
        else:
            # an arm's controller holds state it will not refresh at this substep (the first
            # step after a reset or a state restore runs on the state the reset computed):
            # robosuite's own control, as it is
            env._pre_action(action, True)
            self._load_goals()
        sim.step2()
        if not self._quiet_substeps(1):
            env._update_observables()
        done = 1
        while done < n_sub:
            quiet = self._quiet_substeps(n_sub - done)
            if quiet:
                self._run(quiet)
                done += quiet
            if done < n_sub:  # an observable samples at this substep: robosuite's update
                self._run(1)
                self._write_back()
                env._update_observables()
                done += 1
        self._write_back()
        env.cur_time += env.control_timestep
        if reward:
            value, is_done, info = env._post_action(action)
        else:
            env.done = (env.timestep >= env.horizon) and not env.ignore_done
            value, is_done, info = 0.0, env.done, {}
        return env._get_observations(), value, is_done, info

    def _set_goals(self, action: np.ndarray) -> list[np.ndarray]:
        """`RobotEnv._pre_action` / `FixedBaseRobot.control` up to the torques: robosuite's
        origin update and `set_goal` for every part, and the grippers' commands into `ctrl`."""
        sim = self.env.sim
        out = []
        cutoff = 0
        for robot in self.env.robots:
            robot_action = action[cutoff : cutoff + robot.action_dim]
            cutoff += robot.action_dim
            cc = robot.composite_controller
            cc.update_state()
            cc.set_goal(robot_action)
            cc.update_state()  # as run_controller does
            for part, ctl in cc.part_controllers.items():
                if robot._enabled_parts.get(part, False) and part in cc.grippers:
                    index = robot._ref_actuators_indexes_dict[part]
                    applied = ctl.run_controller()
                    sim.data.ctrl[index] = np.clip(
                        applied, sim.model.actuator_ctrlrange[index, 0], sim.model.actuator_ctrlrange[index, 1]
                    )
            out.append(robot_action)
        return out

    def _quiet_substeps(self, most: int) -> int:
        """How many of the next `most` substeps no observable samples at; advances their timers
        over those substeps exactly as `Observable.update` would."""
        dt = self.env.model_timestep
        groups: dict[tuple[bool, float, float, float], list[Any]] = {}
        for o in self.env._observables.values():
            if o._enabled:
                groups.setdefault(
                    (o._sampled, o._time_since_last_sample, o._sampling_timestep, o._current_delay), []
                ).append(o)
        quiet = most
        for sampled, t, period, delay in groups:
            n = 0
            while n < quiet:
                t_next = t + dt
                if not sampled and (period - delay >= t_next or t_next >= period):
                    break  # samples (or warns and samples) at this substep
                t = t_next
                if t >= period:
                    t %= period
                    sampled = False
                n += 1
            quiet = min(quiet, n)
        if quiet == 0:
            return 0
        for (sampled, t, period, _), members in groups.items():  # advance every timer
            for _ in range(quiet):
                t += dt
                if t >= period:
                    t %= period
                    sampled = False
            for o in members:
                o._time_since_last_sample = t
                o._sampled = sampled
        return quiet

    def _load_goals(self) -> None:
        """The arms' gains, goals and nullspace targets, as set for this policy step."""
        for k, a in enumerate(self._arms):
            c = a.controller
            self._kp[k] = c.kp
            self._kd[k] = c.kd
            self._goal_pos[k] = c.goal_pos
            self._goal_ori[k] = c.goal_ori
            self._initial[k, : len(c.initial_joint)] = c.initial_joint

    def _run(self, count: int, first_step1: bool = True, last_step2: bool = True, refs_only: bool = False) -> None:
        """`count` compiled substeps (`substeps`)."""
        sim = self.env.sim
        m, d = sim.model._model, sim.data._data
        jp, jr, bjp, bjr = self._jac
        substeps(
            m._address,
            d._address,
            count,
            int(first_step1),
            int(last_step2),
            int(refs_only),
            d.qpos,
            d.qvel,
            d.site_xpos,
            d.site_xmat,
            d.qM,
            d.qfrc_bias,
            d.ctrl,
            self._arms_int,
            self._qvel_idx,
            self._qpos_idx,
            self._act_idx,
            self._act_low,
            self._act_high,
            self._kp,
            self._kd,
            self._goal_pos,
            self._goal_ori,
            self._initial,
            self._full_m,
            jp,
            jr,
            bjp,
            bjr,
            self._out_ref,
            self._out_ori,
            self._out_jfull,
            self._out_mass,
            self._out_torques,
            self._out_joint,
        )

    def _write_back(self, fresh: bool = True) -> None:
        """The last compiled substep's controller state into robosuite's arm controllers, as
        their own update and `run_controller` would leave it (`fresh`: due for a refresh)."""
        for k, a in enumerate(self._arms):
            c = a.controller
            nj = int(self._arms_int[k, 4])
            c.origin_pos = self._out_ref[k, 3].copy()
            c.origin_ori = self._out_ori[k, 1].copy()
            c.ref_pos[:] = self._out_ref[k, 0]
            c.ref_ori_mat[:, :] = self._out_ori[k, 0]
            c.ref_pos_vel[:] = self._out_ref[k, 1]
            c.ref_ori_vel[:] = self._out_ref[k, 2]
            c.J_full[:, :] = self._out_jfull[k, :, :nj]
            c.J_pos[:, :] = c.J_full[:3]
            c.J_ori[:, :] = c.J_full[3:]
            c.joint_pos = self._out_joint[k, 0, :nj].copy()
            c.joint_vel = self._out_joint[k, 1, :nj].copy()
            c.mass_matrix = self._out_mass[k, :nj, :nj].copy()
            if fresh:
                c.torques = self._out_torques[k, :nj].copy()
            c.new_update = fresh


def _push_proprioception(robot: Any, action: np.ndarray) -> None:
    """The `policy_step` block of robosuite 1.5.2's `FixedBaseRobot.control`: the robot's
    recent joint positions, actions and torques, and per arm its end effector's force-torque,
    pose, velocity and (averaged) acceleration."""
    import robosuite.utils.transform_utils as T

    robot.recent_qpos.push(robot._joint_positions)
    robot.recent_actions.push(action)
    robot.recent_torques.push(robot.torques)
    for arm in robot.arms:
        controller = robot.part_controllers[arm]
        robot.recent_ee_forcetorques[arm].push(np.concatenate((robot.ee_force[arm], robot.ee_torque[arm])))
        robot.recent_ee_pose[arm].push(np.concatenate((controller.ref_pos, T.mat2quat(controller.ref_ori_mat))))
        robot.recent_ee_vel[arm].push(np.concatenate((controller.ref_pos_vel, controller.ref_ori_vel)))
        robot.recent_ee_vel_buffer[arm].push(np.concatenate((controller.ref_pos_vel, controller.ref_ori_vel)))
        diffs = np.vstack(
            [
                robot.recent_ee_acc[arm].current,
                robot.control_freq * np.diff(robot.recent_ee_vel_buffer[arm].buf, axis=0),
            ]
        )
        ee_acc = np.array([np.convolve(col, np.ones(10) / 10.0, mode="valid")[0] for col in diffs.transpose()])
        robot.recent_ee_acc[arm].push(ee_acc)
