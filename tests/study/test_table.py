"""Table aggregation against hand-computed numbers, the three formats, and the paper's cells."""

from __future__ import annotations

import pytest

from demolearn.study.paper import load_paper_results, paper_for_table, paper_value
from demolearn.study.plan import RunLabels
from demolearn.study.spec import Criterion
from demolearn.study.table import Stat, build_table, render


def _labels(algo: str, task: str, seed: int, obs: str = "low_dim", dataset: str = "ph") -> RunLabels:
    return RunLabels(
        algo=algo, task=task, dataset=dataset, subset="", obs_space=obs, variant="default", grid="", seed=seed
    )


def test_cell_is_mean_and_population_std_in_percent() -> None:
    # (90, 94, 94): mean 92.67, population std sqrt(((-2.67)^2 + 1.33^2 * 2) / 3) = 1.886 (sample std: 2.31)
    assert Stat.of((0.90, 0.94, 0.94)).text() == "92.7 ± 1.9"
    # the paper's CQL Square (MH) 0.7 ± 0.9 is (0, 0, 2)%: only the population std gives 0.9
    assert Stat.of((0.0, 0.0, 0.02)).text() == "0.7 ± 0.9"
    assert Stat.of((1.0, 0.5)).text() == "75.0 ± 25.0 (2)"
    assert Stat.of((0.3,)).text() == "30.0 ± 0.0 (1)"


def test_table_layout_and_formats() -> None:
    runs = [
        _labels(a, t, s, o)
        for a in ("bc", "bc_rnn")
        for t in ("lift", "can")
        for o in ("low_dim", "image")
        for s in range(3)
    ]
    rates = {
        ("bc", "lift", "low_dim"): [0.9, 0.94, 0.94],
        ("bc", "can", "low_dim"): [0.5, 0.5],
        ("bc_rnn", "lift", "image"): [1.0, 1.0, 1.0],
    }
    values = {
        Criterion.BEST: [
            (lab, rates[(lab.algo, lab.task, lab.obs_space)][lab.seed])
            for lab in runs
            if (lab.algo, lab.task, lab.obs_space) in rates
            and lab.seed < len(rates[(lab.algo, lab.task, lab.obs_space)])
        ]
    }
    table = build_table(runs, values)
    md = render(table, "md")
    lines = md.splitlines()
    assert lines[0] == ("| Algorithm | Lift (PH, ld) | Lift (PH, im) | Can (PH, ld) | Can (PH, im) |")
    assert lines[2] == "| BC | 92.7 ± 1.9 | - | 50.0 ± 0.0 (2) | - |"
    assert lines[3] == "| BC-RNN | - | 100.0 ± 0.0 | - | - |"
    assert "population std" in md
    csv = render(table, "csv").splitlines()
    assert csv[1] == "BC,92.7 ± 1.9,,50.0 ± 0.0 (2)," and csv[-1].startswith("# Success rate")
    latex = render(table, "latex")
    assert "BC & $92.7\\pm1.9$ & - & $50.0\\pm0.0$ (2) & - \\\\" in latex and "\\toprule" in latex


def test_several_criteria_become_columns() -> None:
    runs = [_labels("bc", "square", 0)]
    values = {Criterion.BEST: [(runs[0], 0.8)], Criterion.LAST: [(runs[0], 0.6)]}
    md = render(build_table(runs, values), "md")
    assert "| Square (PH) best | Square (PH) last |" in md and "80.0 ± 0.0 (1) | 60.0 ± 0.0 (1)" in md


def test_paper_numbers_are_found_by_our_labels() -> None:
    cells = load_paper_results()
    assert len(cells) > 300
    assert paper_value(algo="bcq", task="lift", dataset="mg").mean == 91.3  # type: ignore[union-attr]
    cell = paper_value(algo="bc_rnn", task="transport", dataset="ph", obs_space="image")
    assert cell is not None and (cell.mean, cell.std, cell.table) == (72.0, 4.3, "table:core_image_all")
    assert paper_value(algo="cql", task="square", dataset="ph", obs_space="image") is None  # "-" in the paper
    assert paper_value(algo="iris", task="can", dataset="paired").mean == 75.3  # type: ignore[union-attr]
    assert paper_value(algo="bc_rnn", task="square", dataset="mh", subset="20_percent").mean == 32.0  # type: ignore[union-attr]
    assert paper_value(algo="bc", task="square", dataset="ph", criterion="lowest_valid_loss").mean == 20.0  # type: ignore[union-attr]
    assert (
        paper_value(algo="bc_rnn", task="square", dataset="ph", obs_space="image", variant="shallow_conv").mean == 50.0
    )  # type: ignore[union-attr]
    with pytest.raises(ValueError):
        paper_value(algo="bc", task="lift", dataset="ph", criterion="median")
    table = build_table(
        [_labels("cql", "lift", 0, dataset="mh")], {Criterion.BEST: [(_labels("cql", "lift", 0, dataset="mh"), 0.5)]}
    )
    assert "50.0 ± 0.0 (1) [paper 56.7 ± 40.3]" in render(table, "md", paper=paper_for_table)


def test_every_registered_algorithm_has_a_table_name() -> None:
    from demolearn.algos.base import algo_names
    from demolearn.algos.titles import ALGO_TITLES

    assert set(algo_names()) <= set(ALGO_TITLES), sorted(set(algo_names()) - set(ALGO_TITLES))
