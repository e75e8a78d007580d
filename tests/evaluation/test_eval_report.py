"""Report writer on synthetic results."""

from __future__ import annotations

import html.parser
from pathlib import Path

import numpy as np

from bilateral_il.evaluation import paper
from bilateral_il.evaluation.metrics import VarianceRatios
from bilateral_il.evaluation.report import (
    AmplitudeRow,
    ReproductionResults,
    RunCell,
    TrainRow,
    agreement_statements,
    write_report,
)


def synthetic_results(tmp_path: Path) -> ReproductionResults:
    cells = []
    for h in paper.HEIGHTS_MM:
        for model, n, cmd in paper.TABLE_II_COLUMNS:
            for seed in range(2):
                ok = paper.TABLE_II[(h, model, n, cmd)]
                if (model, n, cmd, h) == ("s2sm", 5, "conv", 19.0):
                    ok = False  # one disagreement on purpose
                cells.append(RunCell(model, n, cmd, h, seed, ok, "synthetic", {"strokes": 4}))
    ratios = {k: VarianceRatios(v.theta, v.omega, v.tau, v.total) for k, v in paper.TABLE_III.items()}
    ratios[(1, 70.0)] = VarianceRatios(0.5, 0.5, 0.5, 1.5)  # mean 0.5 < 1: disagrees
    traj = tmp_path / "figs" / "traj.png"
    traj.parent.mkdir()
    traj.write_bytes(b"\x89PNG\r\n\x1a\n")
    return ReproductionResults(
        train_rows=[
            TrainRow("s2m", None, 100, 30.0, 0.1, 1.0),
            TrainRow("s2sm", 1, 100, 40.0, 0.1, 1.0),
            TrainRow("s2sm", 5, 300, 120.0, 0.1, 1.0),
            TrainRow("s2sm", 10, 400, 700.0, 2.0, 1.0),
        ],
        run_cells=cells,
        variance_ratios=ratios,
        amplitude_differences=[
            AmplitudeRow("s2m", "conv", 0.05, 0.020),
            AmplitudeRow("s2sm", "conv", 0.02, 0.015),
            AmplitudeRow("s2sm", "fb", 0.03, 0.010),
            AmplitudeRow("sm2sm", "conv", 0.08, 0.030),
            AmplitudeRow("sm2sm", "fb", 0.06, 0.025),
        ],
        figure_paths={"S2SM N=5 fb at 45 mm": traj},
        settings={"preset": "tiny", "seeds": [0, 1], "machine": "2 CPU cores"},
    )


class _Checker(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.imgs = []
        self.tables = 0

    def handle_starttag(self, tag, attrs):
        if tag == "img":
            self.imgs.append(dict(attrs)["src"])
        if tag == "table":
            self.tables += 1


def test_agreement_statements_from_numbers(tmp_path):
    st = agreement_statements(synthetic_results(tmp_path))
    text = "\n".join(st)
    assert "S2SM N=5 fb succeeded at all five heights (paper: all ✓) — agrees." in st
    assert (
        "S2SM N=5 conv succeeded at 70, 55, 45, 31 mm and failed at 19 mm "
        "(paper: all ✓) — disagrees at 19 mm."
    ) in st
    assert "SM2SM N=10 fb succeeded at 31, 19 mm and failed at 70, 55, 45 mm" in text
    assert "(paper: ✓ at 31, 19 mm, − at 70, 55, 45 mm) — agrees." in text
    assert "SM2SM succeeded in 44/60 (73.3 %) of its runs" in text
    assert "S2SM's success rate (96.7 %) is higher than SM2SM's (73.3 %)" in text
    assert (
        "N=1: command feedback reduced the Ŝ–S_res difference (V_total ≥ 1.00) "
        "at 4 of 5 heights (paper: 5 of 5) — disagrees at 70 mm." in text
    )
    assert (
        "N=5: command feedback reduced the Ŝ–S_res difference (V_total ≥ 1.00) "
        "at 3 of 5 heights (paper: 3 of 5) — agrees." in text
    )
    assert "weakest at N=5" in text
    assert "smallest θ1 amplitude difference at 45 mm, N=5 was S2SM conv" in text
    assert "SM2SM: command feedback reduced the τ1 amplitude difference" in text
    assert "S2SM training time grows with N" in text
    assert "Not better than the trivial predictor on validation data: S2SM N=10." in text


def test_write_report_md_html_png(tmp_path):
    res = synthetic_results(tmp_path)
    out = tmp_path / "report"
    md, html_path = write_report(out, res)
    assert md == out / "report.md" and html_path == out / "report.html"
    png = out / "amplitude_difference.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
    text = md.read_text()
    needles = ("S2SM N=5 conv, 19 mm, seed 1: synthetic", "Failed runs (18)",
               "Table I", "Table II", "Table III", "Agreement with the paper",
               "6 min 34 s", "2/2 (paper ✓)", "0/2 (paper −)", "76.7 %", "22/30 (73.3 %)",
               "](amplitude_difference.png)", "](../figs/traj.png)",
               "| 5 | 45 | 0.93 | 0.93 |")  # fmt: skip
    for needle in needles:
        assert needle in text, needle
    page = html_path.read_text()
    checker = _Checker()
    checker.feed(page)
    assert checker.imgs == ["amplitude_difference.png", "../figs/traj.png"]
    assert checker.tables >= 5
    assert "<script" not in page and "http" not in page  # self-contained
    # No temporary files left behind.
    assert sorted(p.name for p in out.iterdir()) == [
        "amplitude_difference.png", "report.html", "report.md"]  # fmt: skip
    assert np.isfinite(res.to_dict()["variance_ratios"]["N=5,h=45"]["mean"])


def test_write_report_empty(tmp_path):
    md, _ = write_report(tmp_path, ReproductionResults())
    text = md.read_text()
    assert "No results to compare yet." in text and "No autonomous runs." in text
    assert not (tmp_path / "amplitude_difference.png").exists()
