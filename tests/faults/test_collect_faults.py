"""Teleoperated collection survives a kill and an error: every demo kept before it stays in the file."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import pytest

from tests.demos.test_teleop import ScriptedOperator

COLLECT = """
import sys
from demolearn.demos.teleop import collect_demos
from demolearn.envs.robosuite_env import RobosuiteEnv, make_env_args
from tests.demos.test_teleop import ScriptedOperator

env_args = make_env_args("lift")
env = RobosuiteEnv(env_args)
env.seed(5)
collect_demos(env, ScriptedOperator(env.env), out=sys.argv[1], env_args=env_args, task="lift", num_demos=50,
              max_steps=200, device_name="scripted", show_progress=False, log=lambda s: print(s, flush=True))
"""


def _demos(path: Path) -> list[str]:
    with h5py.File(path, "r") as f:
        return sorted(f["data"].keys())


def _complete(path: Path) -> int:
    """Open the file as a reader would and check every demo and filter key; return the demo count."""
    with h5py.File(path, "r") as f:
        names = list(f["data"].keys())
        for name in names:
            d = f["data"][name]
            n = int(d.attrs["num_samples"])
            assert d["actions"].shape == (n, 7) and d["states"].shape[0] == n and d["dones"][-1] == 1
            assert d["obs/robot0_eef_pos"].shape[0] == n
        if len(names) >= 2:
            masked = {m.decode() for key in ("train", "valid") for m in f["mask"][key][()]}
            assert masked == set(names)
        return len(names)


def test_sigkill_during_collect_keeps_every_committed_demo(tmp_path: Path) -> None:
    out = tmp_path / "teleop.hdf5"
    root = Path(__file__).resolve().parents[2]
    p = subprocess.Popen(
        [sys.executable, "-c", COLLECT, str(out)],
        cwd=root,
        stdout=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": f"{root}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"},
    )
    assert p.stdout is not None
    kept_lines = 0
    deadline = time.time() + 300
    while kept_lines < 3 and time.time() < deadline:
        line = p.stdout.readline()
        if not line:
            break
        kept_lines += "kept as" in line
    assert kept_lines == 3, "collection did not keep three demos"
    time.sleep(0.05)  # into the fourth attempt (its steps take ~0.1 s since envs step compiled)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    assert _complete(out) >= 3
    assert not [q for q in tmp_path.iterdir() if q.name.startswith(".")], "temp files left behind"


def test_an_error_in_a_later_attempt_keeps_the_earlier_demos(tmp_path: Path) -> None:
    from demolearn.demos.teleop import collect_demos
    from demolearn.envs.robosuite_env import RobosuiteEnv, make_env_args

    class UnpluggedMidway(ScriptedOperator):
        def start_control(self) -> None:
            super().start_control()
            if self.attempt == 3:
                raise OSError("device unplugged")

    env_args = make_env_args("lift")
    env = RobosuiteEnv(env_args)
    env.seed(5)
    out = tmp_path / "teleop.hdf5"
    log: list[str] = []
    with pytest.raises(OSError, match="unplugged"):
        collect_demos(
            env,
            UnpluggedMidway(env.env),
            out=out,
            env_args=env_args,
            task="lift",
            num_demos=5,
            max_steps=200,
            device_name="scripted",
            show_progress=False,
            log=log.append,
        )
    env.close()
    assert _complete(out) == 2 and _demos(out) == ["demo_0", "demo_1"]
    assert any("2 demos kept so far" in line for line in log)
