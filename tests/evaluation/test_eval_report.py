"""Report writer on synthetic results (and the HTML page in a headless browser)."""

from __future__ import annotations

import html.parser
import os
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from bilateral_il.evaluation import paper
from bilateral_il.evaluation.metrics import VarianceRatios
from bilateral_il.experiments.report import (
    CELL_SUCCESS_RATE,
    AmplitudeRow,
    ReproductionResults,
    RunCell,
    SuddenChangeRow,
    TrainRow,
    agreement_statements,
    headline_findings,
    write_report,
)
from bilateral_il.plots import plot_cycles

CHROMIUM = "/usr/bin/chromium"
RUNS_PER_CELL = 10  # 2 training seeds x 5 seeds
#: Strict successes out of 10 per Table II cell: paper ✓ -> 10, paper − -> 2, except these.
SPECIAL = {
    ("s2sm", 5, "conv", 19.0): 7,  # 7/10 is − at the 80 % threshold: disagrees with the paper's ✓
    ("s2sm", 5, "fb", 70.0): 8,  # 8/10 is ✓
}


def _metrics(ok: bool, i: int, variances: list[float] | None) -> dict:
    if ok:
        fid = {"theta1_amplitude_ratio": 1.02, "theta1_period_ratio": 0.98, "stroke_ratio": 1.0,
               "force_mean_n": 0.8, "cycle_rms_rad": 0.02, "max_gap_periods": 0.5}  # fmt: skip
        strict = {"success": True, "reason": "drew like the demonstrations", "failed": []}
    else:
        fid = {"theta1_amplitude_ratio": 1.4, "theta1_period_ratio": 1.2, "stroke_ratio": 0.5,
               "force_mean_n": 1.6, "cycle_rms_rad": 0.09, "max_gap_periods": None}  # fmt: skip
        failed = ["amplitude", "strokes"] if i % 2 == 0 else ["amplitude"]
        strict = {"success": False, "reason": "θ1 amplitude 1.40× the demonstrations'", "failed": failed}
    return {"fidelity": fid, "strict": strict, "variances": variances}


def _runs(model, n, cmd, h, k, protocol="test", variances=None, seeds=5, train_seeds=2):
    out = []
    for i in range(seeds * train_seeds):
        ts, seed = divmod(i, seeds)
        ok = i < k
        loose = ok or seed % 2 == 0
        reason = "drew like the demonstrations" if ok else "θ1 amplitude 1.40× the demonstrations'"
        out.append(RunCell(model, n, cmd, h, 1000 + seed, ok, reason, _metrics(ok, i, variances),
                           train_seed=ts, protocol=protocol, loose=loose))  # fmt: skip
    return out


def _variances(model, n, cmd, h) -> list[float] | None:
    """conv = the paper's ratios, fb = 1, so the ratios computed from the runs are the paper's
    (but at N=1, 70 mm, where fb is worse: a disagreement)."""
    if model != "s2sm":
        return None
    if cmd == "fb":
        return [1.0] * 9
    pr = paper.TABLE_III[(n, h)]
    t, o, q = (0.5, 0.5, 0.5) if (n, h) == (1, 70.0) else (pr.theta, pr.omega, pr.tau)
    return [t] * 3 + [o] * 3 + [q] * 3


def synthetic_results(fig_dir: Path | None = None) -> ReproductionResults:
    cells = []
    for h in paper.HEIGHTS_MM:
        for model, n, cmd in paper.TABLE_II_COLUMNS:
            k = SPECIAL.get((model, n, cmd, h), 10 if paper.TABLE_II[(h, model, n, cmd)] else 2)
            cells += _runs(model, n, cmd, h, k, variances=_variances(model, n, cmd, h))
    for h in (62.0, 38.0, 25.0):  # dev protocol: one training seed, three seeds
        cells += _runs("s2sm", 5, "fb", h, 3, "dev", seeds=3, train_seeds=1)
        cells += _runs("sm2sm", 5, "fb", h, 0, "dev", seeds=3, train_seeds=1)
    train = []
    for ts in (0, 1, 2):
        train += [
            TrainRow("s2m", None, 100, 30.0 + ts, 0.1, 1.0, train_seed=ts),
            TrainRow("s2sm", 1, 100, 40.0 + ts, 0.1, 1.0, train_seed=ts),
            TrainRow("s2sm", 5, 300 + 10 * ts, 120.0 + ts, 0.1, 1.0, train_seed=ts),
            TrainRow("s2sm", 10, 400, 700.0 + ts, 2.0 if ts == 0 else 0.5, 1.0, train_seed=ts),
        ]
    figures = {}
    if fig_dir is not None:
        figures["Cycles at 45 mm"] = _cycle_figure(fig_dir / "cycles_h45.png")
    return ReproductionResults(
        train_rows=train,
        run_cells=cells,
        amplitude_differences=[
            AmplitudeRow("s2m", "conv", 0.05, 0.020),
            AmplitudeRow("s2sm", "conv", 0.02, 0.015),
            AmplitudeRow("s2sm", "fb", 0.03, 0.010),
            AmplitudeRow("sm2sm", "conv", 0.08, 0.030),
            AmplitudeRow("sm2sm", "fb", 0.06, 0.025),
        ],
        figure_paths=figures,
        sudden_changes=[
            SuddenChangeRow("s2sm", 5, "fb", "45,31@6", 9, 10, ("x",), loose_successes=10),
            SuddenChangeRow("sm2sm", 5, "fb", "45,31@6", 4, 10, ("y",) * 6, loose_successes=7),
        ],
        settings={
            "preset": {
                "name": "paper",
                "test_heights_mm": [70.0, 55.0, 45.0, 31.0, 19.0],
                "run_duration_s": 13.0,
                "learning_rate": 0.0012345678901234,
                "configs": [["s2m", 1], ["s2sm", 5]],
                "epochs": None,
            },
            "protocol": {
                "dev_heights_mm": [25.0, 38.0, 62.0],
                "dev_seeds": [500, 501, 502],
                "test_seeds": list(range(1000, 1010)),
                "train_seeds": [0, 1, 2],
            },
            "package_version": "0.3.0",
            "machine": "x86_64, 2 CPU cores, Linux",
            "stage_seconds_when_run": {"collect": 61.234567890123, "train": 3725.5},
            "stage_reused": {"collect": True, "train": False},
        },  # fmt: skip
    )


def _record(amplitude: float, period_s: float, seconds: float = 6.0, touchdown_s: float = 0.5) -> dict:
    t = np.arange(int(seconds * 1000)) * 0.001
    theta = np.stack([amplitude * np.sin(2 * np.pi * t / period_s),
                      0.8 + 0.05 * np.cos(2 * np.pi * t / period_s),
                      -0.3 + 0.02 * np.sin(4 * np.pi * t / period_s)], axis=1)  # fmt: skip
    force = np.where(t >= touchdown_s, 0.8, 0.0)[:, None]
    return {"truth.theta_s": theta, "truth.contact_force_n": force}


def _cycle_figure(path: Path) -> Path:
    demos = [_record(0.30, 1.0), _record(0.31, 1.02)]
    ref = np.stack([0.3 * np.sin(2 * np.pi * np.linspace(0, 1, 50))] * 3, axis=1)
    return plot_cycles([_record(0.42, 1.2)], ["S2SM N=5 fb, 45 mm"], ref, demos, path, title="45 mm")


class _Checker(html.parser.HTMLParser):
    def __init__(self):
        super().__init__()
        self.imgs = []
        self.tables = 0
        self.classes = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if tag == "img":
            self.imgs.append(a["src"])
        if tag == "table":
            self.tables += 1
        if a.get("class"):
            self.classes.append(a["class"])


def _section(md: str, heading: str) -> str:
    """The Markdown from ``## heading`` to the next ``## ``."""
    start = md.index(f"## {heading}")
    nxt = md.find("\n## ", start + 1)
    return md[start : nxt if nxt >= 0 else None]


def _row(section: str, label: str) -> list[str]:
    line = next(ln for ln in section.splitlines() if ln.startswith(f"| {label} |"))
    return [c.strip() for c in line.strip("|").split("|")]


def test_threshold_is_80_percent():
    assert CELL_SUCCESS_RATE == 0.8


def test_agreement_statements_from_numbers():
    st = agreement_statements(synthetic_results())
    text = "\n".join(st)
    assert "S2SM N=5 fb succeeded at all five heights (paper: all ✓) — agrees." in st  # 8/10 at 70 mm
    assert (
        "S2SM N=5 conv succeeded at 70, 55, 45, 31 mm and failed at 19 mm "
        "(paper: all ✓) — disagrees at 19 mm."  # 7/10 at 19 mm
    ) in st
    assert "SM2SM N=10 fb succeeded at 31, 19 mm and failed at 70, 55, 45 mm" in text
    assert "(paper: ✓ at 31, 19 mm, − at 70, 55, 45 mm) — agrees." in text
    # SM2SM: 22 ✓ cells x 10 + 8 − cells x 2 = 236 of 300
    assert "SM2SM succeeded (strict) in 236/300 (79 %, 95 % CI 74–83 %) of its test runs" in text
    assert "S2SM's strict success rate (98.3 %) is higher than SM2SM's (78.7 %)" in text
    assert (
        "N=1: command feedback reduced the aligned Ŝ–S_res difference (V_total ≥ 1.00) "
        "at 4 of 5 heights (paper: 5 of 5) — disagrees at 70 mm." in text
    )
    assert (
        "N=5: command feedback reduced the aligned Ŝ–S_res difference (V_total ≥ 1.00) "
        "at 3 of 5 heights (paper: 3 of 5) — agrees." in text
    )
    assert "weakest at N=5" in text
    assert "smallest θ1 amplitude difference at 45 mm, N=5 was S2SM conv" in text
    assert "SM2SM: command feedback reduced the τ1 amplitude difference" in text
    assert "S2SM training time grows with N" in text and "mean over training seeds" in text
    worse = "Not better than the trivial predictor on validation data: S2SM N=10 (1 of 3 training seeds)."
    assert worse in text


def test_headline_findings():
    hl = "\n".join(headline_findings(synthetic_results()))
    assert "Strict success on the test protocol: S2SM 295/300 (98 %, 95 % CI 96–99 %)" in hl
    assert "64 of 65 Table II cells agree with the paper's ✓/− under the strict rule" in hl
    assert "in 12 of 15 S2SM (N, height) cells (paper: 13 of 15" in hl
    assert "the sign agrees with the paper in 14 of 15" in hl
    assert "passed A and B without drawing like the demonstrations, most often for amplitude" in hl
    assert "Dev protocol (62, 38, 25 mm), strict: S2SM 9/9" in hl and "SM2SM 0/9" in hl


def test_write_report_md_html_png(tmp_path):
    res = synthetic_results()
    out = tmp_path / "report"
    md, html_path = write_report(out, res)
    assert md == out / "report.md" and html_path == out / "report.html"
    png = out / "amplitude_difference.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
    text = md.read_text()
    # headline findings come before the detail
    assert text.index("## Headline findings") < text.index("## Table II") < text.index("## Table III")

    t2 = _section(text, "Table II")
    fb5 = _row(t2, "S2SM N=5 fb")
    assert fb5[1] == "8/10 [0.49–0.94] ✓ · paper ✓"  # 70 mm: 8/10 is ✓
    assert fb5[2] == "10/10 [0.72–1.00] ✓ · paper ✓"
    conv5 = _row(t2, "S2SM N=5 conv")
    assert conv5[5] == "7/10 [0.40–0.89] − · paper ✓"  # 19 mm: 7/10 is −
    assert _row(t2, "SM2SM N=10 fb")[1] == "2/10 [0.06–0.51] − · paper −"
    assert conv5[6] == "47/50 [0.84–0.98]"  # all heights
    # the loose table: failed runs with even seeds passed A and B
    assert "The same cells under the loose rule" in t2
    assert "| SM2SM N=10 fb | 7/10 [0.40–0.89] − · paper − |" in t2
    assert "| S2SM | 295/300 [0.96–0.99] |" in t2

    fid = _section(text, "Fidelity to the demonstrations")
    # 26 of its 50 runs succeeded: the medians are those of the successes
    medians = ["50", "1.02", "0.98", "1.00", "0.80", "0.020", "amplitude (24/50)"]
    assert _row(fid, "SM2SM N=10 fb")[1:] == medians
    assert _row(fid, "S2M conv")[-1] == "none"
    assert "| SM2SM N=10 fb | 70 mm | 10 | 1.40 | 1.20 | 0.50 | 1.60 | 0.090 | amplitude (8/10) |" in fid

    t3 = _section(text, "Table III")
    assert "Ŝ[t], made one policy step earlier" in t3 and "S_res[t]" in t3
    assert "| 5 | 45 | 0.93 | 0.93 |" in t3
    assert "| 1 | 70 | 0.50 | 2.03 |" in t3 and "| no | 0/10 |" in t3
    assert "agrees with the paper in 14 of 15 cells" in t3

    dev = _section(text, "Dev protocol")
    assert "Every choice" in dev and "25, 38, 62 mm" in dev and "500, 501, 502" in dev
    assert "1000–1009" in dev
    assert _row(dev, "S2SM N=5 fb")[1:4] == ["3/3 [0.44–1.00] ✓", "3/3 [0.44–1.00] ✓", "3/3 [0.44–1.00] ✓"]

    t1 = _section(text, "Table I: training")
    assert _row(t1, "S2SM")[:5] == ["S2SM", "1", "3 (0, 1, 2)", "100", "41.0 s (40.0 s–42.0 s)"]
    assert "6 min 34 s" in t1

    sudden = _section(text, "Sudden change")
    assert "| SM2SM N=5 fb | 4/10 [0.17–0.69] · loose 7/10 |" in sudden

    settings = _section(text, "Settings")
    assert "| preset.test_heights_mm | 70, 55, 45, 31, 19 mm |" in settings
    assert "| preset.learning_rate | 0.001235 |" in settings
    assert "| preset.configs | s2m 1; s2sm 5 |" in settings
    assert "| protocol.test_seeds | 1000–1009 |" in settings
    assert "| stage_seconds_when_run.collect | 1 min 01 s |" in settings
    assert "| stage_seconds_when_run.train | 1 h 02 min |" in settings
    assert "| stage_reused.collect | yes |" in settings
    assert not re.search(r"\d\.\d{7,}", settings), settings  # no 15-digit floats
    assert "{" not in settings and "[" not in settings  # no JSON

    for needle in ("Agreement with the paper", "76.7 %", "22/30", "](amplitude_difference.png)",
                   "training seed 1, seed 1004: θ1 amplitude"):  # fmt: skip
        assert needle in text, needle

    page = html_path.read_text()
    checker = _Checker()
    checker.feed(page)
    assert checker.imgs == ["amplitude_difference.png"]
    assert checker.tables >= 10
    assert "rate r8" in checker.classes and "rate r10" in checker.classes
    assert "rate r7 differs" in checker.classes  # 7/10 where the paper has ✓
    assert 'class="legend"' in page and "data-broken-images" in page
    assert "http" not in page  # self-contained
    # No temporary files left behind.
    assert sorted(p.name for p in out.iterdir()) == [
        "amplitude_difference.png", "report.html", "report.md"]  # fmt: skip
    assert np.isfinite(res.to_dict()["run_cells"][0]["metrics"]["fidelity"]["stroke_ratio"])


def test_given_variance_ratios_are_used(tmp_path):
    res = ReproductionResults(
        run_cells=_runs("s2sm", 5, "conv", 45.0, 10) + _runs("s2sm", 5, "fb", 45.0, 10),
        variance_ratios={(5, 45.0): VarianceRatios(2.0, 2.0, 2.0, 6.0)},
    )
    md, _ = write_report(tmp_path, res)
    assert "| 5 | 45 | 2.00 | 0.93 |" in _section(md.read_text(), "Table III")


def test_cells_without_new_fields(tmp_path):
    """Older results: no protocol, loose, fidelity: the report still renders what it has."""
    cells = [RunCell("s2sm", 5, "fb", 45.0, s, s < 4, "r") for s in range(5)]
    md, _ = write_report(tmp_path, ReproductionResults(run_cells=cells, settings={"preset": "tiny"}))
    text = md.read_text()
    assert "| S2SM N=5 fb | 4/5 [0.38–0.96] ✓ · paper ✓ | 4/5 [0.38–0.96] |" in text
    assert "loose rule" not in _section(text, "Table II")
    assert "No fidelity figures" in text and "No dev-protocol runs" in text
    assert "| preset | tiny |" in text


def test_write_report_empty(tmp_path):
    md, _ = write_report(tmp_path, ReproductionResults())
    text = md.read_text()
    assert "No results to compare yet." in text and "No autonomous runs." in text
    assert "No test-protocol runs." in text
    assert not (tmp_path / "amplitude_difference.png").exists()


def test_plot_cycles(tmp_path):
    png = _cycle_figure(tmp_path / "c.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20000
    # a run that never touches and no demonstrations still draws
    no_touch = _record(0.3, 1.0, touchdown_s=99.0)
    png2 = plot_cycles([no_touch], ["stuck"], None, None, tmp_path / "d.png")
    assert png2.stat().st_size > 5000


# --------------------------------------------------------------------------- headless browser


def _dump_dom(page: Path, profile: Path) -> str:
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
           "--disable-background-networking", "--disable-component-update", "--disable-sync",
           "--disable-dev-shm-usage", f"--user-data-dir={profile}", "--virtual-time-budget=5000",
           "--dump-dom", page.resolve().as_uri()]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60, env={**os.environ, "LANG": "C.UTF-8"})
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout


@pytest.mark.skipif(
    not Path(CHROMIUM).exists() and not os.environ.get("CI"),
    reason="chromium is not installed (CI installs it and runs this test)",
)
def test_report_html_in_headless_chromium(tmp_path):
    assert Path(CHROMIUM).exists(), "CI must install chromium (.ci/run)"
    out = tmp_path / "report"
    res = synthetic_results(tmp_path / "figs")
    _, page = write_report(out, res)
    dom = _dump_dom(page, tmp_path / "profile")
    assert "<title>bilateral-il reproduction report</title>" in dom
    assert "<h2>Table II: success per model, N, command and paper height (test protocol)</h2>" in dom
    m = re.search(r'<body[^>]*data-broken-images="(\d+)"', dom)
    assert m, "the page's load handler did not run"
    assert m.group(1) == "0", "an image did not load"
    assert re.search(r'<body[^>]*data-images="2"', dom)  # amplitude figure + cycle figure

    # The same check catches a missing figure.
    (tmp_path / "figs" / "cycles_h45.png").unlink()
    shutil.rmtree(tmp_path / "profile", ignore_errors=True)
    _, page = write_report(out, res)
    dom = _dump_dom(page, tmp_path / "profile")
    assert re.search(r'<body[^>]*data-broken-images="1"', dom)
    assert "image did not load: ../figs/cycles_h45.png" in dom


def test_per_training_seed_table_splits_each_column_by_seed(tmp_path):
    res = synthetic_results()
    md = write_report(tmp_path, res)[0].read_text()
    sec = _section(md, "Per training seed")
    row = _row(sec, "S2SM N=5 conv")
    assert len(row) == 1 + 2  # two training seeds
    test = [int(cell.split("·")[1].split("/")[0]) for cell in row[1:]]
    cells = [c for c in res.run_cells if (c.model, c.n, c.command, c.protocol) == ("s2sm", 5, "conv", "test")]
    assert sum(test) == sum(c.success for c in cells)  # every test success counted once
    assert test[0] > test[1]  # the synthetic runs succeed on training seed 0 first


def test_clips_are_linked_from_table_ii_and_the_sudden_change_table(tmp_path):
    from dataclasses import replace

    from bilateral_il.render.report_clips import ClipRow

    clips = [
        ClipRow("s2sm", 5, "fb", "45", "test", "clips/s2sm-fb-h45.mp4", 0.0, 6.0, "runs/a"),
        ClipRow("sm2sm", 5, "fb", "45,31@6", "sudden", "clips/sm2sm-sudden.mp4", 4.0, 10.0, "runs/b"),
    ]
    md_path, html_path = write_report(tmp_path, replace(synthetic_results(), clips=clips))
    md, page = md_path.read_text(), html_path.read_text()
    table_ii = _section(md, "Table II")
    assert _row(table_ii, "S2SM N=5 fb")[-1] == f"[▶ 45 mm]({clips[0].path})"
    assert _row(table_ii, "S2SM N=5 conv")[-1] == "—"  # no clip for that row
    sudden = _section(md, "Sudden change")
    assert _row(sudden, "SM2SM N=5 fb")[-1] == f"[▶ 45,31@6]({clips[1].path})"
    assert f'<a href="{clips[0].path}">' in page
    assert page.count("<video ") == 2 and 'preload="none"' in page
    # without clips, no clip column
    md_plain = write_report(tmp_path / "plain", synthetic_results())[0].read_text()
    header = next(ln for ln in _section(md_plain, "Table II").splitlines() if ln.startswith("| model / N"))
    assert "clip" not in header and "clip" in next(
        ln for ln in table_ii.splitlines() if ln.startswith("| model / N"))  # fmt: skip


def test_the_headline_says_which_family_imitates_best_and_by_how_much():
    from types import SimpleNamespace as R

    from bilateral_il.experiments.agreement import _best_family

    (text,) = _best_family({"s2sm": R(k=40, n=100), "act": R(k=47, n=50), "lerobot_act": R(k=15, n=50)})
    assert text.startswith("The family that imitates best here")
    assert "ACT 47/50 (94 %" in text and "54 points above the next" in text  # 94 % - 40 %
    assert text.index("S2SM 40/100") < text.index("LeRobot ACT 15/50")
    assert _best_family({"s2sm": R(k=1, n=2)}) == []
