"""The HTML report of a real tiny study, opened in a real headless browser; and the rank statistics."""

from __future__ import annotations

import io
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from demolearn.study.analysis import selection_losses, spearman
from demolearn.study.paper import paper_value
from demolearn.study.runner import run_study
from demolearn.study.spec import Criterion, load_spec
from demolearn.study.store import ResultStore
from demolearn.study.table import build_table
from tests.study.conftest import tiny_toml

BROWSERS = ("chromium-headless-shell", "chromium", "chromium-browser", "google-chrome")
REPORT_SCHEDULE = {
    "train.num_epochs": "3",
    "eval.episodes": "2",
    "eval.horizon": "10",
    "eval.video_episodes": "1",
    "eval.video_size": "48",
}
"""Three evaluated epochs (a rank correlation needs 3) and a small rollout video at each."""


def _browser() -> str | None:
    return next((path for name in BROWSERS if (path := shutil.which(name))), None)


def _chrome(*args: str) -> subprocess.CompletedProcess[str]:
    browser = _browser()
    assert browser is not None
    # --no-sandbox: CI runs as root, where Chromium's sandbox refuses to start.
    return subprocess.run(
        [
            browser,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--hide-scrollbars",
            "--virtual-time-budget=5000",
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )


@pytest.fixture(scope="module")
def report_study(lift_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real 2-seed BC study with rollouts and videos at every epoch; returns its database."""
    root = tmp_path_factory.mktemp("report")
    spec = root / "tiny.toml"
    spec.write_text(tiny_toml(lift_dataset, extra=REPORT_SCHEDULE))
    db = root / "s.sqlite"
    report = run_study(load_spec(spec), db, show_progress=False, out=io.StringIO())
    assert report.trained == 2
    return db


def test_spearman_matches_the_definition_with_ties() -> None:
    assert spearman([1, 2, 3, 4], [10, 20, 30, 40]) == pytest.approx(1.0)
    assert spearman([1, 2, 3, 4], [4, 3, 2, 1]) == pytest.approx(-1.0)
    assert spearman([1, 2, 3], [0.5, 0.5, 0.5]) is None  # every rollout failed: undefined, not 0
    assert spearman([1, 2], [1, 2]) is None
    # ties share their average rank: ranks x (1, 2, 3, 4), y (1.5, 1.5, 3, 4) -> Pearson of the ranks
    rx, ry = np.array([1, 2, 3, 4.0]), np.array([1.5, 1.5, 3, 4])
    expected = float(np.corrcoef(rx, ry)[0, 1])
    assert spearman([0.1, 0.2, 0.3, 0.4], [0.0, 0.0, 0.5, 1.0]) == pytest.approx(expected)
    scipy_stats = pytest.importorskip("scipy.stats")
    x, y = [3.0, 1.0, 4.0, 1.0, 5.0, 9.0, 2.0], [2.0, 7.0, 1.0, 8.0, 2.0, 8.0, 1.0]
    assert spearman(x, y) == pytest.approx(float(scipy_stats.spearmanr(x, y).statistic))


def test_selection_losses_compare_criteria_on_the_same_seeds() -> None:
    row, col = ("bc", "default", ""), ("lift", "ph", "", "low_dim", Criterion.BEST)
    best, lvl, last = Criterion.BEST, Criterion.LOWEST_VALID_LOSS, Criterion.LAST
    rates = {
        "a": {best: 0.8, lvl: 0.4, last: 0.6},
        "b": {best: 0.6, lvl: 0.6, last: 0.5},
        "c": {best: 1.0, lvl: None, last: 1.0},
    }  # no validation loss: left out of the comparison
    (cell,) = selection_losses(rates, {k: (row, col) for k in rates})
    assert cell.n == 2 and cell.success[best] == pytest.approx(0.7)
    assert cell.loss[lvl] == pytest.approx(0.2) and cell.loss[last] == pytest.approx(0.15)


def test_report_is_self_contained_and_renders_in_a_headless_browser(report_study: Path, tmp_path: Path) -> None:
    from demolearn.cli import main

    out = tmp_path / "report.html"
    assert main(["report", str(report_study), "--out", str(out)]) == 0
    page = out.read_text()
    # self-contained: nothing to fetch, no script; figures and videos are data URIs
    assert not re.search(r"""(src|href)=["'](?!data:|file:)""", page), "an external reference"
    assert "<script" not in page and "http://" not in page and "https://" not in page
    assert page.count('<img class="curve"') == 1 and page.count("data:image/png;base64,") == 1
    assert page.count("data:video/mp4;base64,") >= 2  # each run's best checkpoint at least

    with ResultStore(report_study, readonly=True) as store:
        labels = [r.labels for r in store.runs("tiny")]
        cells = {
            c: build_table(labels, {c: store.criterion_values("tiny", c)}) for c in (Criterion.BEST, Criterion.LAST)
        }
    expected = [next(iter(t.cells.values())).text() for t in cells.values()]
    paper = paper_value(algo="bc", task="lift", dataset="ph")
    assert paper is not None

    browser = _browser()
    if browser is None:
        pytest.skip("no headless browser: apt-get install chromium-headless-shell (make setup does, as root)")
    # Measure what the browser drew: a copy of the page with a probe that writes sizes into the DOM.
    probe = tmp_path / "probe.html"
    probe.write_text(
        page.replace(
            "</body>",
            """<script>
      addEventListener('load', () => {
        const p = document.createElement('pre'); p.id = 'probe';
        p.textContent = [...document.querySelectorAll('img.curve')].map(
          i => `img ${i.naturalWidth}x${i.naturalHeight} ${Math.round(i.getBoundingClientRect().width)}`).join('\\n');
        document.body.appendChild(p);
      });</script></body>""",
        )
    )
    dom = _chrome("--dump-dom", probe.as_uri()).stdout
    assert "<h1>Study <code>tiny</code></h1>" in dom
    for text in expected:  # the `study table` cells, best and last
        assert f'<span class="ours">{text}</span>' in dom
    assert f"paper {paper.stat.text()}" in dom and "table:core_low_dim_all" in dom
    assert "Do offline signals rank checkpoints?" in dom and "Policy selection" in dom
    assert "The paper's lessons on this database" in dom and "L1 (history helps on human data" in dom
    ((width, height, shown),) = [tuple(map(int, re.findall(r"\d+", m))) for m in re.findall(r"img \d+x\d+ \d+", dom)]
    assert width >= 600 and height >= 200 and shown >= 600, "the learning-curve PNG did not decode or draw"

    shot = tmp_path / "report.png"
    _chrome(f"--screenshot={shot}", "--window-size=1200,2000", out.as_uri())
    import imageio.v3 as iio

    pixels = iio.imread(shot)[..., :3].reshape(-1, 3)
    colours = len(np.unique(pixels, axis=0))
    not_white = float((pixels.min(axis=1) < 240).mean())
    assert colours > 200 and not_white > 0.03, f"blank-looking screenshot: {colours} colours, {not_white:.1%} ink"


def test_report_links_videos_instead_of_embedding_them_on_request(
    report_study: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`--embed-videos-mb 0`: a small page whose videos are file links; a negative size is refused."""
    from demolearn.cli import main

    small = tmp_path / "small.html"
    assert main(["report", str(report_study), "--out", str(small), "--embed-videos-mb", "0"]) == 0
    page = small.read_text()
    assert "data:video/mp4;base64," not in page
    # the full page embeds >= 2 (the test above); here each is a link instead, relative to the page
    # (a page moved with its database and runs keeps its links, and names no home folder)
    import re
    import urllib.parse

    hrefs = re.findall(r'<a href="([^"]+)">', page)
    assert len(hrefs) >= 2 and len(hrefs) == page.count("not embedded")
    assert all(not h.startswith(("/", "file:")) and (small.parent / urllib.parse.unquote(h)).is_file() for h in hrefs)
    capsys.readouterr()
    assert main(["report", str(report_study), "--out", str(tmp_path / "x.html"), "--embed-videos-mb", "-1"]) == 2
    err = capsys.readouterr().err
    assert "--embed-videos-mb" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.html").exists()
