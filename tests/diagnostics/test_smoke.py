"""Every diagnostic in `diagnostics/` on a tiny real run: 4 scripted Lift demos, CQL and BCQ (with its
perturbation actor) trained 2 epochs of 5 steps with `epoch_N.pt` kept each epoch, no rollouts during training. Each test runs
the script's `main` in-process, as `python -m diagnostics.NAME` would, and reads what it printed."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from demolearn.cli import main as demolearn
from demolearn.train.run_folder import read_run
from diagnostics import (
    algo_table,
    bcq_samples,
    bcq_spread,
    cql_diagnose,
    cql_runs,
    critic_reach,
    mg_calibration,
    precision_check,
    rollout_trace,
)

ROOT = Path(__file__).resolve().parents[2]
TINY = [
    "--set",
    "train.num_epochs=1",
    "--set",
    "train.steps_per_epoch=5",
    "--set",
    "eval.every_epochs=0",
    "--set",
    "train.batch_size=8",
    "--set",
    "train.valid_batches=1",
]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("diag") / "lift4.hdf5"
    assert demolearn(["generate", "--task", "lift", "--num-demos", "4", "--seed", "0", "--out", str(out)]) == 0
    return out


def _train(dataset: Path, out: Path, algo: str, *extra: str) -> Path:
    args = [
        "train",
        "--algo",
        algo,
        "--dataset",
        str(dataset),
        "--out",
        str(out),
        "--quiet",
        *TINY,
        "--set",
        "train.num_epochs=2",
        "--set",
        "train.save_every_epochs=1",
        "--set",
        "train.num_threads=1",
        *extra,
    ]
    assert demolearn(args) == 0
    return out


@pytest.fixture(scope="module")
def cql_run(dataset: Path) -> Path:
    return _train(dataset, dataset.parent / "run_cql", "cql")


@pytest.fixture(scope="module")
def bcq_run(dataset: Path) -> Path:
    return _train(dataset, dataset.parent / "run_bcq", "bcq", "--set", "algo_config.use_actor=true")


def _lines(capsys: pytest.CaptureFixture[str], prefix: str) -> list[str]:
    return [line for line in capsys.readouterr().out.splitlines() if line.startswith(prefix)]


def _fields(line: str) -> dict[str, str]:
    return dict(re.findall(r"(\S+?)=(\S+)", line))


def test_cql_diagnose_judges_every_epoch_checkpoint(cql_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cql_diagnose.main([str(cql_run)])
    out = capsys.readouterr().out.splitlines()
    assert out[-1] == f"diagnose: run={cql_run.name} epochs=1,2 success=-,-"  # no rollouts were run
    rows = [line.split() for line in out if re.match(r"\s+[12] ", line)]
    assert [r[0] for r in rows] == ["1", "2"]
    for r in rows:
        act_mse, grip_agree, mc = float(r[4]), float(r[5]), float(r[7])
        assert act_mse > 0 and 0 <= grip_agree <= 1
        assert mc > 0  # the valid demo succeeds, so its discounted returns are positive
    assert rows[0][7] == rows[1][7]  # the Monte-Carlo returns are the data's, not the checkpoint's


def test_cql_diagnose_refuses_another_algorithm(bcq_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        cql_diagnose.main([str(bcq_run)])
    assert exc.value.code == 2
    assert "key 'algo' is 'bcq' (fix: pass a cql run; for the critic of BCQ" in capsys.readouterr().err


def test_critic_reach_bins_the_demos_by_steps_to_reward(bcq_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    critic_reach.main([str(bcq_run)])
    out = capsys.readouterr().out
    reach = [_fields(line) for line in out.splitlines() if line.startswith("reach:")]
    assert [(r["epoch"], r["steps"]) for r in reach] == [("1", "5"), ("2", "10")]
    config = read_run(bcq_run).config()
    assert config is not None
    assert all(float(r["tau"]) == config["algo_config"]["target_tau"] and r["reach"] == "-1" for r in reach)
    assert "3 demos, 3 reach a reward" in out  # the train split's 3 demos all succeed
    at_reward = [line.split() for line in out.splitlines() if line.strip().startswith("0-0 ")]
    assert len(at_reward) == 2 and all(row[3] == "1.000" for row in at_reward)  # G = r = 1 at the reward


def test_bcq_spread_measures_the_samplers_draws(bcq_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bcq_spread.main([str(bcq_run), "--states", "40"])
    rows = [_fields(line) for line in _lines(capsys, "spread:")]
    assert [r["epoch"] for r in rows] == ["1", "2"]
    for r in rows:
        assert r["gen_std"] == "-"  # a scripted PH file, not generated MG
        assert float(r["draw_std"]) > 0 and float(r["resid_std"]) > 0  # the cVAE's draws differ
        assert float(r["actor_shift"]) > 0  # the run has a perturbation actor


def test_bcq_samples_rolls_out_each_setting(bcq_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    ckpt = read_run(bcq_run).checkpoint("last")
    assert ckpt is not None
    bcq_samples.main([str(ckpt), "--n", "1,2:noactor", "--episodes", "1", "--horizon", "10"])
    rows = [_fields(line) for line in _lines(capsys, "bcq_samples:")]
    assert [(r["N"], r["actor"] == "no") for r in rows] == [("1", False), ("2", True)]
    assert all(r["success"] == "0.00" and r["episodes"] == "1" for r in rows)  # 10 steps cannot lift the cube


def test_bcq_samples_refuses_another_algorithm(cql_run: Path) -> None:
    with pytest.raises(SystemExit, match="a cql checkpoint"):
        bcq_samples.main([str(read_run(cql_run).checkpoint("last")), "--episodes", "1"])


def test_rollout_trace_prints_every_kth_step(cql_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rollout_trace.main([str(read_run(cql_run).checkpoint("last")), "--steps", "10", "--every", "5"])
    out = capsys.readouterr().out.splitlines()
    assert [line.split()[3] for line in out if line.startswith("episode 0 step")] == ["0", "5"]
    assert all("gripper_qpos" in line and "object_z" in line for line in out[:-1])
    assert out[-1] == "episode 0: no success in 10 steps"


def test_mg_calibration_reports_a_skills_rate(capsys: pytest.CaptureFixture[str]) -> None:
    from demolearn.demos.mg import MG_TASKS

    mg_calibration.main(["--task", "lift", "--skills", "0.9", "--rollouts", "1"])
    (row,) = [_fields(line) for line in _lines(capsys, "mg:")]
    wins = int(row["success"].split("/")[0])
    assert row["task"] == "lift" and row["skill"] == "0.9" and row["success"] in ("0/1", "1/1")
    assert float(row["rate"]) == wins
    assert row["noise_std"] == f"{MG_TASKS['lift'].model.noise_std(0.9):.3f}"


def test_algo_table_trains_and_tabulates(dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    algo_table.main(["--dataset", str(dataset), "--algos", "bc", "--out-dir", str(tmp_path), *TINY])
    out = capsys.readouterr().out
    (record,) = [json.loads(line) for line in (tmp_path / "results.jsonl").read_text().splitlines()]
    assert record["algo"] == "bc" and record["preset"] == "ph" and record["train_steps_per_s"] > 0
    assert "| algo | best success |" in out and out.count("| bc | - (ep None) | - | - |") == 2
    assert read_run(tmp_path / "bc").summary() is not None


def test_algo_table_refuses_an_unknown_algorithm(dataset: Path, tmp_path: Path) -> None:
    with pytest.raises(SystemExit, match="unknown algorithm 'nope'"):
        algo_table.main(["--dataset", str(dataset), "--algos", "nope", "--out-dir", str(tmp_path)])


def test_precision_check_runs_then_resumes(dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    args = [
        "--dataset",
        f"lift={dataset}",
        "--out",
        str(tmp_path),
        "--seeds",
        "0",
        "--precisions",
        "fp32",
        "--algo",
        "bc",
        "--parallel",
        "1",
        *TINY,
    ]
    precision_check.main(args)
    out = capsys.readouterr().out
    assert "1 runs, 0 already done" in out and re.search(r"lift fp32 seed 0: ok in \d+ s", out)
    row = re.search(r"\| lift \| fp32 \| - \| - \| ([\d.]+) \|", out)
    assert row and float(row.group(1)) > 0
    precision_check.main(args)  # the finished run's summary.json is kept: nothing trains again
    again = capsys.readouterr().out
    assert "1 runs, 1 already done" in again and row.group(0) in again


@pytest.fixture(scope="module")
def lessons_db(tmp_path_factory: pytest.TempPathFactory) -> Path:
    db = tmp_path_factory.mktemp("lessons") / "lessons.sqlite"
    assert demolearn(["study", "restore", str(ROOT / "studies" / "results" / "lessons.sql"), str(db)]) == 0
    return db


def test_cql_runs_tabulates_a_studys_cql_runs(lessons_db: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cql_runs.main([str(lessons_db), "--study", "core"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].startswith("| CQL | seed | success by epoch | entropy | alpha' | CQL gap | Q target | wall |")
    rows = [line.split(" | ") for line in lines[2:]]
    assert len(rows) == 18  # Lift and Can x PH, MH, MG x 3 seeds, all done in the committed dump
    assert [r[0] for r in rows[:3]] == ["| Lift MG"] * 3 and all(r[-1].endswith("min |") for r in rows)


def test_cql_runs_names_an_unknown_study(lessons_db: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert cql_runs.main([str(lessons_db), "--study", "no-such-study"]) == 2
    assert capsys.readouterr().err.startswith("cql_runs: error:")
