"""Spec expansion: the built-ins' sizes, TOML axes, exclusions and the command-line scaling flags."""

from __future__ import annotations

from pathlib import Path

import pytest

from demolearn.cli import main
from demolearn.errors import DemolearnError
from demolearn.study.builtin import BUILTINS, builtin_spec
from demolearn.study.plan import expand
from demolearn.study.spec import ScaleOptions, load_spec, scale_spec
from demolearn.train.config import ObsSpace


def _expand(spec, tmp_path: Path):  # type: ignore[no-untyped-def]
    return expand(spec, cache_dir=tmp_path, runs_dir=tmp_path / "runs")


@pytest.mark.parametrize(
    ("name", "runs"),
    [
        ("core", 579),
        ("mh-quality", 606),
        ("dataset-size", 144),
        ("obs-ablation", 96),
        ("hyper-ablation", 120),
        ("selection", 24),
    ],
)
def test_builtin_sizes_follow_the_paper(name: str, runs: int, tmp_path: Path) -> None:
    # core: 11 datasets x 10 algos low-dim + (11 x 8 image - 5 CQL cells the paper left out), x 3 seeds
    assert len(_expand(builtin_spec(name), tmp_path)) == runs


def test_core_with_the_paper_algorithms_is_the_paper_grid(tmp_path: Path) -> None:
    # the paper's six: 11 datasets x 6 low-dim + (11 x 4 image - 5 CQL cells it left out), x 3 seeds
    spec = scale_spec(builtin_spec("core"), ScaleOptions(algos=("bc", "bc_rnn", "bcq", "cql", "hbc", "iris")))
    assert len(_expand(spec, tmp_path)) == 315
    assert {"bc_transformer", "diffusion_policy", "iql", "td3_bc"} <= set(builtin_spec("core").algos)


def test_scaling_flags_cut_core(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert (
        main(
            [
                "study",
                "show",
                "core",
                "--tasks",
                "lift",
                "--datasets",
                "ph",
                "--seeds",
                "1",
                "--db",
                str(tmp_path / "s.sqlite"),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    # 10 algorithms low-dim + image for all but HBC and IRIS
    assert out.startswith("study core: 18 runs")
    assert " hbc lift ph low_dim seed 0" in out and " hbc lift ph image" not in out
    spec = scale_spec(
        builtin_spec("core"),
        ScaleOptions(tasks=("lift", "can"), algos=("bc_rnn",), seeds=2, obs_spaces=(ObsSpace.LOW_DIM,)),
    )
    runs = _expand(spec, tmp_path)
    # lift and can each have MG, PH, MH: 6 datasets x 1 algo x 2 seeds
    assert len(runs) == 12 and {r.labels.seed for r in runs} == {0, 1}


def test_selection_reuses_core_runs(tmp_path: Path) -> None:
    core = {r.run_id for r in _expand(builtin_spec("core"), tmp_path)}
    selection = {r.run_id for r in _expand(builtin_spec("selection"), tmp_path)}
    assert selection <= core
    ablation_defaults = {
        r.run_id for r in _expand(builtin_spec("hyper-ablation"), tmp_path) if r.labels.variant == "default"
    }
    assert ablation_defaults <= core


def test_ablation_variants(tmp_path: Path) -> None:
    runs = _expand(scale_spec(builtin_spec("hyper-ablation"), ScaleOptions(tasks=("square",), seeds=1)), tmp_path)
    by = {(r.labels.variant, r.labels.obs_space, r.labels.dataset): r.config for r in runs}
    assert by[("larger_lr", "low_dim", "ph")].algo_config.lr == 1e-3
    assert by[("no_gmm", "image", "mh")].algo_config.head.kind.value == "deterministic"
    assert by[("smaller_rnn", "low_dim", "ph")].algo_config.rnn_hidden == 100
    assert by[("smaller_rnn", "image", "ph")].algo_config.rnn_hidden == 400
    assert by[("shallow_conv", "image", "ph")].obs.image_encoder == "shallow_conv"
    assert ("shallow_conv", "low_dim", "ph") not in by and ("larger_mlp", "image", "ph") not in by
    obs = _expand(scale_spec(builtin_spec("obs-ablation"), ScaleOptions(tasks=("square",), seeds=1)), tmp_path)
    variants = {(r.labels.variant, r.labels.obs_space) for r in obs}
    assert ("no_wrist", "low_dim") not in variants and ("no_wrist", "image") in variants
    no_wrist = next(r.config for r in obs if r.labels.variant == "no_wrist")
    assert no_wrist.obs.rgb == ("agentview_image",)


def test_subsets_select_filter_keys(tmp_path: Path) -> None:
    runs = _expand(
        scale_spec(
            builtin_spec("mh-quality"),
            ScaleOptions(tasks=("can",), algos=("bc",), seeds=1, obs_spaces=(ObsSpace.LOW_DIM,)),
        ),
        tmp_path,
    )
    keys = {
        (r.labels.dataset, r.labels.subset): (r.config.train.filter_key, r.config.train.valid_filter_key) for r in runs
    }
    assert keys[("mh", "worse_okay")] == ("worse_okay_train", "worse_okay_valid")
    assert keys[("paired", "")] == ("train", "valid")
    assert len(runs) == 7


def test_toml_grid_variants_and_exclude(lift_dataset: Path, tmp_path: Path) -> None:
    path = tmp_path / "grid.toml"
    path.write_text(f'''
algos = ["bc", "bc_rnn"]
seeds = [3, 4]
[[datasets]]
path = "{lift_dataset}"
[grid]
"train.lr" = ["1e-3", "1e-4"]
"train.batch_size" = [8, 16]
[[variants]]
name = "default"
[[variants]]
name = "wide"
set = {{ "algo_config.actor_layers" = [64, 64] }}
[[exclude]]
algo = "bc_rnn"
variant = "wide"
''')
    spec = load_spec(path)
    assert spec.name == "grid"
    runs = _expand(spec, tmp_path)
    # (bc: 2 variants + bc_rnn: 1) x 4 grid points x 2 seeds
    assert len(runs) == 24
    assert {r.labels.grid for r in runs} == {
        f"train.lr={a},train.batch_size={b}" for a in ("1e-3", "1e-4") for b in ("8", "16")
    }
    wide = [r for r in runs if r.labels.variant == "wide"]
    assert all(r.config.algo_config.actor_layers == (64, 64) for r in wide)
    assert {r.config.train.batch_size for r in runs} == {8, 16}
    assert len({r.run_id for r in runs}) == 24
    assert all(Path(r.config.out_dir) == tmp_path / "runs" / r.run_id for r in runs)


@pytest.mark.parametrize(
    ("body", "message"),
    [
        ('algos = ["nope"]\n[[datasets]]\ntask = "lift"', "unknown algorithm"),
        ('colour = "red"\n[[datasets]]\ntask = "lift"', "unknown config key 'colour'"),
        ('[[datasets]]\ntask = "lift"\n[overrides]\n"train.nope" = "1"', "unknown config key 'nope'"),
        ('[[datasets]]\ntask = "tool_hang"\ntype = "mh"', "has no MH dataset"),
        ("algos = [", "not valid TOML"),
        ('algos = []\n[[datasets]]\ntask = "lift"', "empty 'algos'"),
    ],
)
def test_bad_specs_say_what_to_fix(body: str, message: str, tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(body)
    with pytest.raises(DemolearnError, match=message):
        _expand(load_spec(path), tmp_path)


def test_bad_spec_exits_2_with_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["study", "show", "no-such-study"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "unknown study 'no-such-study'" in err


def test_every_builtin_is_listed(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["study", "list"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in BUILTINS)


@pytest.mark.parametrize(
    ("body", "key", "fix"),
    [
        ('datasets = "x"\n', "key 'datasets'", "[[datasets]]"),
        ('overrides = [1, 2]\n[[datasets]]\ntask = "lift"\n', "key 'overrides'", "[overrides]"),
        ('variants = ["a"]\n[[datasets]]\ntask = "lift"\n', "key 'variants[0]'", "[[variants]]"),
        ('exclude = [1]\n[[datasets]]\ntask = "lift"\n', "key 'exclude[0]'", "[[exclude]]"),
        ('seeds = [inf]\n[[datasets]]\ntask = "lift"\n', "key 'seeds'", "integer from 0"),
        ('seeds = [1.5]\n[[datasets]]\ntask = "lift"\n', "key 'seeds'", "integer from 0"),
        ('seeds = 1000000000\n[[datasets]]\ntask = "lift"\n', "key 'seeds'", "integer from 1 to 1000"),
        ('[[datasets]]\ntask = "lift"\nnum_demos = nan\n', "key 'datasets[0].num_demos'", "integer from 1"),
        ('[[datasets]]\ntask = "lift"\n[[variants]]\nname = "a"\nset = [1]\n', "key 'variants[0].set'", "set = {"),
    ],
)
def test_mistyped_toml_is_one_line_naming_file_key_and_fix(
    body: str, key: str, fix: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(body)
    assert main(["study", "show", str(path), "--db", str(tmp_path / "s.sqlite")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(path) in err[0] and key in err[0] and fix in err[0], err
