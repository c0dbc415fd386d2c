"""Teleoperated collection, driven by a scripted device with robosuite's real Device interface."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest

from demolearn.cli import main
from demolearn.data.playback import replay_demo
from demolearn.demos.teleop import collect_demos, device_base_class, open_device
from demolearn.errors import DemolearnError

Device = device_base_class()


class ScriptedOperator(Device):  # type: ignore[misc, valid-type]
    """Plays a fixed script of device inputs, the way a person at a 3D mouse would: move above the
    cube, descend, close the gripper, lift. Its first attempt presses reset after `reset_at` inputs.
    The device's outputs go through robosuite's own `Device.input2action`."""

    def __init__(self, env: object, reset_at: int | None = None) -> None:
        super().__init__(env)
        self._reset_internal_state()
        self.attempt = 0
        self.reset_at = reset_at
        self.inputs: list[dict[str, object]] = []

    def start_control(self) -> None:
        self._reset_internal_state()
        self.t, self.phase, self.closed_for = 0, 0, 0
        self.attempt += 1

    def get_controller_state(self) -> dict[str, object]:
        self.t += 1
        sim = self.env.sim
        cube = np.array(sim.data.body_xpos[self.env.cube_body_id])
        eef = np.array(sim.data.site_xpos[self.env.robots[0].eef_site_id["right"]])
        script = [cube + [0, 0, 0.06], cube + [0, 0, -0.005], eef, cube + [0, 0, 0.15]]
        target = script[self.phase]
        if self.phase < 2 and np.linalg.norm(target - eef) < (0.01 if self.phase == 0 else 0.008):
            self.phase += 1
        elif self.phase == 2:
            self.closed_for += 1
            self.phase += self.closed_for > 8
        state = {
            "dpos": target - eef,
            "rotation": np.eye(3),
            "raw_drotation": np.zeros(3),
            "grasp": self.phase >= 2,
            "reset": self.attempt == 1 and self.t == self.reset_at,
            "base_mode": False,
        }
        self.inputs.append(state)
        return state

    def _postprocess_device_outputs(self, dpos: np.ndarray, drotation: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.clip(dpos * 25.0, -1.0, 1.0), np.zeros(3)


def test_collect_with_scripted_device(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    from demolearn.envs.robosuite_env import RobosuiteEnv, make_env_args

    env_args = make_env_args("lift")
    env = RobosuiteEnv(env_args)
    env.seed(5)
    device = ScriptedOperator(env.env, reset_at=6)
    out = tmp_path / "teleop.hdf5"
    log: list[str] = []
    result = collect_demos(
        env,
        device,
        out=out,
        env_args=env_args,
        task="lift",
        num_demos=2,
        max_steps=200,
        device_name="scripted",
        show_progress=False,
        log=log.append,
        operator_id="tester",
        max_attempts=4,
    )
    assert result["num_demos"] == 2 and result["attempts"] == 3
    assert "discarded" in log[0] and "kept as demo_0" in log[1]
    with h5py.File(out) as f:
        assert json.loads(f["data"].attrs["env_args"]) == env_args
        d = f["data/demo_1"]
        n = d.attrs["num_samples"]
        assert d["actions"].shape == (n, 7) and d["states"].shape[0] == n
        assert d["rewards"][-1] == 1 and d["dones"][-1] == 1 and d.attrs["operator_id"] == "tester"
        assert d["actions"][:, 6].max() == 1.0 and d["actions"][:, 6].min() == -1.0  # gripper opened, closed
        np.testing.assert_array_equal(d["obs/robot0_eef_pos"][1:], d["next_obs/robot0_eef_pos"][:-1])
        assert {"train", "valid"} <= set(f["mask"])
        # the recorded actions replay to the recorded states, and solve the task
        for name in ("demo_0", "demo_1"):
            d = f["data"][name]
            replay = replay_demo(
                env,
                name,
                d["states"][()],
                d["actions"][()],
                d.attrs["model_file"],
                use_actions=True,
                rewards=d["rewards"][()],
            )
            assert replay.success and replay.recorded_success and replay.drift is not None and replay.drift < 1e-9
    env.close()
    code = main(["dataset", "info", str(out)])
    assert code == 0 and "tester" in capsys.readouterr().out


def _with_collect(build_parser: Callable[[], argparse.ArgumentParser]) -> Callable[[], argparse.ArgumentParser]:
    """`demolearn`'s parser with `collect` registered (until cli.py registers it itself)."""
    from demolearn.demos.collect import add_collect_command

    def build() -> argparse.ArgumentParser:
        parser = build_parser()
        sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        if "collect" not in sub.choices:
            add_collect_command(sub)
        return parser

    return build


def test_collect_without_display_is_one_clear_line(
    capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from demolearn import cli

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(cli, "build_parser", _with_collect(cli.build_parser))
    out = tmp_path / "human.hdf5"
    code = main(["collect", "--task", "lift", "--device", "keyboard", "--out", str(out), "--num-demos", "2"])
    line = capsys.readouterr().err.strip().splitlines()[-1]
    assert code == 2 and "no display" in line and "DISPLAY" in line and "fix:" in line
    assert not out.exists()
    with pytest.raises(SystemExit):
        main(["collect", "--help"])
    assert "--device" in capsys.readouterr().out


def test_device_drivers_fail_clearly_without_a_display() -> None:
    import os

    class _Env:
        env = None

    with pytest.raises(DemolearnError, match="unknown device 'joystick'"):
        open_device("joystick", _Env())
    if os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"):
        pytest.skip("a display is present: robosuite's drivers load here")
    for kind in ("keyboard", "spacemouse"):
        with pytest.raises(DemolearnError, match=f"cannot load robosuite's {kind} driver.*fix: "):
            open_device(kind, _Env())
