"""Worker pools end with a clear error, never a hang, when a worker dies, segfaults, hangs or cannot start.

Generation, extraction and evaluation workers are faulted for real (`injection`): they SIGKILL
themselves, read address 0, or sleep at a given step of their first episode. Each run must end
within `BOUND_S` with a `WorkerError` naming the worker, its pid, what it was doing and how it
ended; generation and extraction leave no file behind.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from demolearn.demos.cli import build_dataset
from demolearn.envs.faults import FAULT_ENV
from demolearn.envs.pool import EnvPool
from demolearn.envs.robosuite_setup import make_env_args
from demolearn.errors import DemolearnError, WorkerError
from tests.faults.injection import BOUND_S, env_args_of, untrained_bc, within

DEATHS = [("kill", "was killed by SIGKILL"), ("segv", r"crashed \(SIGSEGV\)")]


def _left_over(out: Path) -> list[Path]:
    return [p for p in out.parent.iterdir() if p.name.startswith((out.name, f".{out.name}"))]


def _generate(out: Path, *, timeout_s: float | None = None, env_args: dict[str, Any] | None = None) -> None:
    """4 Lift PH demos by 2 workers, written to `out` (`timeout_s` for one demo)."""
    from demolearn.demos.generate import generate
    from demolearn.demos.recipes import make_jobs

    kwargs = {"timeout_s": timeout_s} if timeout_s is not None else {}
    writer, _, _ = generate(
        task="lift",
        jobs=make_jobs("lift", "ph", 4, 0),
        out=out,
        env_args=env_args or make_env_args("lift"),
        seed=0,
        max_steps=200,
        workers=2,
        attrs={},
        show_progress=False,
        **kwargs,
    )
    writer.commit()


# ------------------------------------------------------------------------------------- generation
@pytest.mark.parametrize(("kind", "how"), DEATHS)
def test_generation_worker_death_is_one_clear_error(
    kind: str, how: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(FAULT_ENV, f"{kind}:10")
    out = tmp_path / "lift.hdf5"
    _, err = within(
        BOUND_S, build_dataset, task="lift", recipe="ph", num_demos=4, out=out, workers=2, show_progress=False
    )
    assert isinstance(err, WorkerError), err
    assert "\n" not in str(err)
    assert err.exit_code == 1  # the CLI's exit status: a failed run, not bad input
    assert re.search(rf"generation worker \d \(pid \d+\) {how} .*while making demo \d", str(err)), str(err)
    assert _left_over(out) == []


def test_hung_generation_worker_is_stopped_after_its_timeout(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(FAULT_ENV, "hang:10")
    out = tmp_path / "lift.hdf5"
    _, err = within(BOUND_S, _generate, out, timeout_s=4.0)
    assert isinstance(err, WorkerError), err
    assert "sent nothing for 4 s while making demo" in str(err) and "hung" in str(err)
    assert _left_over(out) == []


def test_generation_initializer_failure_is_an_error_not_endless_respawns(tmp_path: Path) -> None:
    bad = make_env_args("lift")
    bad["env_kwargs"]["robots"] = ["NoSuchRobot"]  # fails inside each worker, as a missing EGL would
    out = tmp_path / "lift.hdf5"
    _, err = within(BOUND_S, _generate, out, env_args=bad)
    assert isinstance(err, WorkerError), err
    assert "generation worker" in str(err) and "could not start" in str(err) and "NoSuchRobot" in str(err)
    assert _left_over(out) == []


def test_cli_reports_a_killed_worker_in_one_line(tmp_path: Path) -> None:
    out = tmp_path / "lift.hdf5"
    env = {**os.environ, FAULT_ENV: "kill:10", "DEMOLEARN_NO_PROGRESS": "1"}
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "demolearn.cli",
            "generate",
            "--task",
            "lift",
            "--num-demos",
            "4",
            "--workers",
            "2",
            "--out",
            str(out),
        ],
        check=False,
        env=env,
        capture_output=True,
        text=True,
        timeout=BOUND_S,
    )
    assert proc.returncode == 1, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("demolearn: error: generation worker") and "SIGKILL" in last, proc.stderr
    assert "Traceback" not in proc.stderr
    assert _left_over(out) == []


# ------------------------------------------------------------------------------------- extraction
def _extract(src: Path, out: Path, timeout_s: float = 600.0) -> None:
    from demolearn.data.extract import ExtractOptions, extract_obs

    extract_obs(src, out, ExtractOptions(workers=2, timeout_s=timeout_s), show_progress=False)


@pytest.mark.parametrize(("kind", "how"), DEATHS)
def test_extraction_worker_death_is_one_clear_error(
    kind: str, how: str, tiny_lift: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(FAULT_ENV, f"{kind}:0")  # extraction steps once per demo: its last action
    out = tmp_path / "re.hdf5"
    _, err = within(BOUND_S, _extract, tiny_lift, out)
    assert isinstance(err, WorkerError), err
    assert re.search(rf"extraction worker \d \(pid \d+\) {how} .*while replaying demo_\d", str(err)), str(err)
    assert _left_over(out) == []


def test_hung_extraction_worker_is_stopped_after_its_timeout(
    tiny_lift: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(FAULT_ENV, "hang:0")
    out = tmp_path / "re.hdf5"
    _, err = within(BOUND_S, _extract, tiny_lift, out, 4.0)
    assert isinstance(err, WorkerError), err
    assert "sent nothing for 4 s while replaying demo_" in str(err)
    assert _left_over(out) == []


# ------------------------------------------------------------------------------------- evaluation
def _evaluate(dataset: Path, workers: int, timeout_s: float = 300.0, episodes: int = 4) -> Any:
    from demolearn.train.evaluate import run_rollouts

    with EnvPool(env_args_of(dataset), workers, timeout_s=timeout_s) as pool:
        return run_rollouts(untrained_bc(dataset), pool, episodes=episodes, horizon=8, show_progress=False)


@pytest.mark.parametrize(("kind", "how"), DEATHS)
def test_rollout_worker_death_is_one_clear_error(
    kind: str, how: str, tiny_lift: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(FAULT_ENV, f"{kind}:3")
    _, err = within(BOUND_S, _evaluate, tiny_lift, 2)
    assert isinstance(err, WorkerError), err  # not a raw EOFError
    assert re.search(rf"rollout worker \d \(pid \d+\) {how}.* while running 'step' \(episode [01]\)", str(err)), str(
        err
    )


def test_hung_rollout_worker_is_stopped_after_its_timeout(tiny_lift: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(FAULT_ENV, "hang:3")
    _, err = within(BOUND_S, _evaluate, tiny_lift, 2, 4.0)
    assert isinstance(err, WorkerError), err
    assert "sent nothing for 4 s while running 'step' (episode" in str(err)


def test_rollout_worker_initializer_failure_is_an_error(tiny_lift: Path) -> None:
    bad = env_args_of(tiny_lift)
    bad["env_kwargs"]["robots"] = ["NoSuchRobot"]
    _, err = within(BOUND_S, EnvPool, bad, 2)
    assert isinstance(err, WorkerError) and "rollout worker" in str(err) and "could not start" in str(err), err


def test_programming_errors_in_workers_propagate(tiny_lift: Path) -> None:
    """Only an unstable simulation is a crashed episode: a bug in a worker is raised in the parent, as itself
    (a bad action, a `DemolearnError`, in `test_wrong_policy_output_is_an_error_not_zero_success`)."""

    def calls() -> BaseException:
        with EnvPool(env_args_of(tiny_lift), 2) as pool, pytest.raises(TypeError) as info:
            pool.call({0: ("reset", (0, False)), 1: ("reset", None)})  # cannot unpack None: a bug, not a crash
        return info.value

    exc, err = within(BOUND_S, calls)
    assert err is None, err
    assert any("raised in rollout worker 1" in note for note in exc.__notes__)


def test_wrong_policy_output_is_an_error_not_zero_success(tiny_lift: Path) -> None:
    from demolearn.train.evaluate import run_rollouts

    class Wrong:
        def __init__(self, algo: Any) -> None:
            self.algo, self.obs_specs = algo, algo.obs_specs

        def reset(self, n: int) -> None:
            self.algo.reset(n)

        def reset_env(self, i: int) -> None:
            self.algo.reset_env(i)

        def act(self, obs: Any) -> Any:
            return self.algo.act(obs)[:, :6]  # one action dim short

    def run(workers: int) -> None:
        with EnvPool(env_args_of(tiny_lift), workers) as pool:
            run_rollouts(Wrong(untrained_bc(tiny_lift)), pool, episodes=2, horizon=5, show_progress=False)  # type: ignore[arg-type]

    for workers in (1, 2):
        _, err = within(BOUND_S, run, workers)
        assert isinstance(err, DemolearnError) and "action has shape (6,)" in str(err), err
