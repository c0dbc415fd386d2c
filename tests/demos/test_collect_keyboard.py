"""`demolearn collect --device keyboard` as a person runs it: robosuite's Keyboard driver and
on-screen viewer on a real X server (Xvfb), driven by keystrokes (xdotool).

The keystrokes are planned from the scene `--scene-seed` gives (the cube's position read from an
env seeded the same way): a key press moves the arm's target by one step of robosuite's keyboard
(one control step at full delta, about 1.2 cm), so the script moves over the cube, closes the
gripper and lifts. The demo it records must validate and replay to the same states.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from demolearn.data.hdf5_io import read_env_args
from demolearn.data.validate import validate
from demolearn.envs.robosuite_env import RobosuiteEnv, make_env_args

pytestmark = pytest.mark.skipif(
    shutil.which("Xvfb") is None or shutil.which("xdotool") is None,
    reason="needs Xvfb and xdotool (Debian: apt-get install xvfb xdotool; make setup does it as root)",
)

SCENE_SEED = 3
PRESS_M = 0.012
"""How far one key press moves the end effector (measured: 1.1-1.3 cm)."""


def _plan(seed: int) -> list[str]:
    """Keys from the start pose over the cube of scene `seed`, down to it, close, up."""
    env = RobosuiteEnv(make_env_args("lift"))
    env.seed(seed)
    obs = env.reset()
    env.close()
    eef, cube = obs["robot0_eef_pos"], obs["object"][:3]
    dx, dy, dz = cube[0] - eef[0], cube[1] - eef[1], (cube[2] + 0.005) - eef[2]
    keys = ["Down" if dx > 0 else "Up"] * round(abs(dx) / PRESS_M)
    keys += ["Right" if dy > 0 else "Left"] * round(abs(dy) / PRESS_M)
    keys += ["period"] * round(abs(dz) / PRESS_M)
    return keys + ["PAUSE", "space", "PAUSE", "PAUSE"] + ["semicolon"] * 8


def _xvfb() -> tuple[subprocess.Popen[bytes], str]:
    read, write = os.pipe()
    server = subprocess.Popen(
        ["Xvfb", "-displayfd", str(write), "-screen", "0", "1024x768x24", "-nolisten", "tcp"],
        pass_fds=(write,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(write)
    with os.fdopen(read) as f:
        number = f.readline().strip()
    assert number, "Xvfb did not report a display"
    return server, f":{number}"


def test_keyboard_collection_under_xvfb(tmp_path: Path) -> None:
    server, display = _xvfb()
    out = tmp_path / "keyboard.hdf5"
    env = {**os.environ, "DISPLAY": display, "MUJOCO_GL": "glfw"}
    collect = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "demolearn.cli",
            "collect",
            "--task",
            "lift",
            "--device",
            "keyboard",
            "--out",
            str(out),
            "--num-demos",
            "1",
            "--max-steps",
            "900",
            "--scene-seed",
            str(SCENE_SEED),
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    try:
        keys = _plan(SCENE_SEED)
        time.sleep(15)  # the env, the viewer window and the first reset
        assert collect.poll() is None, collect.stdout.read().decode() if collect.stdout else ""
        for key in keys:
            if key != "PAUSE":
                subprocess.run(["xdotool", "key", key], env=env, check=True)
            time.sleep(1.0 if key == "PAUSE" else 0.4)  # several control steps between presses
        output, _ = collect.communicate(timeout=120)
    finally:
        if collect.poll() is None:
            collect.kill()
        server.terminate()
        server.wait()
    text = output.decode(errors="replace")
    assert collect.returncode == 0, text[-2000:]
    assert f"wrote {out}: 1 demos" in text, text[-2000:]
    assert validate(out) == [], "the recorded file validates"
    with h5py.File(out) as f:
        demo = f["data/demo_0"]
        states, actions, model = demo["states"][()], demo["actions"][()], demo.attrs["model_file"]
        assert demo["rewards"][-1] == 1.0
        replay = RobosuiteEnv(read_env_args(f))
    replay.reset_to(states[0], model)
    for t, action in enumerate(actions):
        np.testing.assert_allclose(replay.get_state(), states[t], atol=1e-9, err_msg=f"step {t}")
        replay.step(action)
    assert replay.is_success(), "the recorded actions replay to the lifted cube"
    replay.close()
