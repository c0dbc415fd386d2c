"""Env steps per second: robosuite 1.5.2's `env.step`, demolearn's `RobosuiteEnv.step`, and the physics alone.

    python benchmarks/env_speed.py [--tasks lift,can,square,transport,tool_hang] [--steps 300] [--repeats 3]

Per task, one seeded episode of the task's scripted demonstrator (operator `better_1`, fixed
length `--steps`: reaches, grasps, contacts) is recorded once. From its first state, the same
actions are then played:

- `robosuite`: robosuite's own `env.step` (demolearn's env built with `fast_step=False`, its
  robosuite env stepped directly: nothing of demolearn's around it);
- `demolearn`: `RobosuiteEnv.step`, the compiled control loop (`envs.fast_step`), with everything
  demolearn does per step (action checks, instability checks, observation conversion, success);
- `physics`: MuJoCo alone at the same states: per step, the recorded state and controls are set
  and `mj_step` runs once per substep (25 at 20 Hz control); only the `mj_step` calls are timed.
  No implementation that steps these physics can be faster.

Times are process CPU time (`time.process_time`, one thread; the machine may be shared), best of
`--repeats`, the three interleaved. Also printed per task: how far the two paths' states drift
apart (max |state difference| at 50 and at all steps) beside how far robosuite drifts from itself
when its start state is perturbed by 1e-15, the float noise the compiled loop's different
rounding amounts to. Lines `ratio: TASK demolearn/robosuite=R demolearn/physics=P`.
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import mujoco
import numpy as np
from lstm_roofline import cpu_facts  # a sibling script: run as `python benchmarks/env_speed.py`

from demolearn.demos.profiles import profile_for
from demolearn.demos.rollout import record_episode
from demolearn.demos.scripted.base import get_demonstrator
from demolearn.envs.robosuite_env import RobosuiteEnv, make_env_args


def record(task: str, steps: int) -> tuple[dict[str, Any], np.ndarray, np.ndarray, str]:
    args = make_env_args(task)
    env = RobosuiteEnv(args)
    env.seed(5)
    ep = record_episode(
        env,
        get_demonstrator(task),
        profile_for("better_1", task),
        np.random.default_rng(5),
        max_steps=steps,
        fixed_length=steps,
    )
    env.close()
    return args, ep.states[0], ep.actions, ep.model_xml


def play(
    step: Any,
    env: RobosuiteEnv,
    start: np.ndarray,
    xml: str,
    actions: np.ndarray,
    keep: list[tuple[np.ndarray, np.ndarray]] | None = None,
) -> tuple[float, np.ndarray]:
    """CPU seconds of `step(a)` over `actions` from `start`; the states visited."""
    env.reset_to(start, xml)
    states = np.empty((len(actions), start.shape[0]))
    t = 0.0
    for i, a in enumerate(actions):
        if keep is not None:
            keep.append((env.get_state(), env.sim.data.ctrl.copy()))
        t0 = time.process_time()
        step(a)
        t += time.process_time() - t0
        states[i] = env.get_state()
    return t, states


def physics_seconds(env: RobosuiteEnv, visited: list[tuple[np.ndarray, np.ndarray]], substeps: int) -> float:
    m, d = env.sim.model._model, env.sim.data._data
    t = 0.0
    for state, ctrl in visited:
        env.sim.set_state_from_flattened(state)
        d.ctrl[:] = ctrl
        mujoco.mj_forward(m, d)
        t0 = time.process_time()
        for _ in range(substeps):
            mujoco.mj_step(m, d)
        t += time.process_time() - t0
    return t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="lift,can,square,transport,tool_hang")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    import robosuite

    cpu, flags = cpu_facts()
    print(
        f"env_speed: {cpu} ({', '.join(f'{k}={v}' for k, v in flags.items())}); robosuite {robosuite.__version__}, mujoco {mujoco.__version__}; "
        f"{args.steps} scripted steps per task, best of {args.repeats}, process CPU time"
    )
    print(
        "| task | physics alone (mj_step x substeps) | robosuite env.step | demolearn RobosuiteEnv.step "
        "| demolearn / robosuite | demolearn / physics |"
    )
    print("|---|---|---|---|---|---|")
    lines = []
    for task in args.tasks.split(","):
        env_args, start, actions, xml = record(task, args.steps)
        ref = RobosuiteEnv(env_args, fast_step=False)
        ours = RobosuiteEnv(env_args)
        assert ours.fast_step, f"{task}: the compiled loop does not cover this config"
        substeps = int(ref.env.control_timestep / ref.env.model_timestep)
        play(ours.step, ours, start, xml, actions[:5])  # warm-up (compile / load the cache)
        best = {"robosuite": np.inf, "demolearn": np.inf, "physics": np.inf}
        for _ in range(args.repeats):
            t_ref, s_ref = play(ref.env.step, ref, start, xml, actions)
            visited: list[tuple[np.ndarray, np.ndarray]] = []
            t_ours, s_ours = play(ours.step, ours, start, xml, actions, keep=visited)
            t_phys = physics_seconds(ref, visited, substeps)
            best["robosuite"] = min(best["robosuite"], t_ref)
            best["demolearn"] = min(best["demolearn"], t_ours)
            best["physics"] = min(best["physics"], t_phys)
        rate = {k: len(actions) / v for k, v in best.items()}
        drift = np.abs(s_ours - s_ref).max(axis=1)
        # robosuite against itself, its start perturbed by 1e-15 (a velocity, so the state is valid)
        perturbed = start.copy()
        perturbed[1 + ref.sim.model.nq] += 1e-15
        _, s_pert = play(ref.env.step, ref, perturbed, xml, actions)
        self_drift = np.abs(s_pert - s_ref).max(axis=1)
        print(
            f"| {task} | {rate['physics']:.0f} | {rate['robosuite']:.0f} | {rate['demolearn']:.0f} "
            f"| {rate['demolearn'] / rate['robosuite']:.2f}x | {rate['demolearn'] / rate['physics']:.2f}x |"
        )
        lines.append(
            f"ratio: {task} demolearn/robosuite={rate['demolearn'] / rate['robosuite']:.2f} "
            f"demolearn/physics={rate['demolearn'] / rate['physics']:.2f} "
            f"steps_per_s robosuite={rate['robosuite']:.0f} demolearn={rate['demolearn']:.0f} "
            f"physics={rate['physics']:.0f}"
        )
        lines.append(
            f"drift: {task} ours-vs-robosuite max|dstate| 50 steps {drift[:50].max():.1e}, "
            f"{len(actions)} steps {drift.max():.1e}; robosuite-vs-itself (start +1e-15) "
            f"{self_drift[:50].max():.1e} / {self_drift.max():.1e}"
        )
        ref.close()
        ours.close()
    print("\n".join(lines))


if __name__ == "__main__":
    main()
