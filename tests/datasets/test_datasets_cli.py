"""``bilateral-il info`` and ``bilateral-il plot`` on a small dataset; the plot functions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bilateral_il import cli, plots
from bilateral_il.datasets import DatasetWriter, load_dataset
from bilateral_il.signals import COLUMNS, DEMO_COLUMNS
from bilateral_il.task import DrawingTask

PNG = b"\x89PNG\r\n\x1a\n"


def stroke_record(seed: int, height_mm: float, length: int = 1500) -> dict[str, np.ndarray]:
    """A demonstration-like record: θ1 swings, the pen draws an arc, contact after 0.3 s."""
    rng = np.random.default_rng(seed)
    t = np.arange(length) * 1e-3
    rec = {c: 0.01 * rng.standard_normal((length, *COLUMNS[c].shape)) for c in DEMO_COLUMNS}
    theta1 = 0.3 * np.sin(2 * np.pi * t / 1.2)
    rec["action"][:, 0] = theta1
    rec["observation.state"][:, 0] = theta1 - 0.01
    r = DrawingTask().arc_radius_m
    rec["truth.pen_tip_m"] = np.stack([r * np.cos(theta1), r * np.sin(theta1), 0 * t], axis=1)
    rec["truth.contact_force_n"] = np.where(t > 0.3, 1.0, 0.0)[:, None]
    rec["truth.paper_height_m"] = np.full((length, 1), height_mm / 1000)
    return rec


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("cli") / "demos"
    with DatasetWriter(root) as w:
        for i, h in enumerate((70.0, 45.0, 45.0)):
            metrics = {"sync_position_rms_rad": 0.0012 + i, "contact_fraction": 0.8}
            meta = {"paper_height_mm": h, "seed": i, "metrics": metrics}
            w.add_episode(stroke_record(i, h), meta)
    return root


def test_info_prints_summary(dataset: Path, capsys) -> None:
    assert cli.main(["info", str(dataset)]) == 0
    out = capsys.readouterr().out
    assert "episodes: 3  frames: 4500  duration: 4.50 s total" in out
    assert "paper heights [mm]: 45 (2 ep), 70 (1 ep)" in out
    assert "channels: 16 columns, 56 values per frame" in out
    line = next(ln for ln in out.splitlines() if "action.theta1_rad" in ln)
    lo, hi = (float(v) for v in line.split()[1:3])
    assert lo == pytest.approx(-0.3, abs=0.03) and hi == pytest.approx(0.3, abs=0.03)
    ep1 = next(ln for ln in out.splitlines() if ln.strip().startswith("#1"))
    assert "h=45 mm" in ep1 and "1.50 s" in ep1 and "seed=1" in ep1
    assert "sync_position_rms_rad=1.001" in ep1 and "contact_fraction=0.8" in ep1


def test_info_missing_path_is_a_user_error(tmp_path: Path, capsys) -> None:
    assert cli.main(["info", str(tmp_path / "nope")]) == 2
    assert "no such dataset folder" in capsys.readouterr().err


def test_plot_writes_one_set_per_height(dataset: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "figs"
    assert cli.main(["plot", str(dataset), "--out", str(out)]) == 0
    names = sorted(p.name for p in out.iterdir() if p.name != ".bilateral-il.json")  # + its marker
    assert names == sorted(
        f"{kind}_h{h}mm.png" for kind in ("joints", "theta1_tau1", "pen") for h in (45, 70)
    )
    for p in out.glob("*.png"):
        data = p.read_bytes()
        assert data.startswith(PNG) and len(data) > 10_000
    assert str(out / "pen_h45mm.png") in capsys.readouterr().out
    assert cli.main(["plot", str(dataset), "--out", str(out), "--episodes", "7"]) == 2


def test_plot_functions_take_autonomous_records(dataset: Path, tmp_path: Path) -> None:
    ep = load_dataset(dataset).episodes[0]
    auto = {k: v for k, v in ep.columns.items() if k != "action"}  # autonomous: no master
    auto["command.state"] = ep.columns["action"]
    p = plots.plot_joints([auto, ep.columns], ["run", "demo"], tmp_path / "j.png", title="t")
    assert p == tmp_path / "j.png" and p.read_bytes().startswith(PNG)
    p = plots.plot_theta1_tau1([auto], ["run"], tmp_path / "a" / "t.png")
    assert p.read_bytes().startswith(PNG)
    p = plots.plot_pen_trace([auto], ["run"], tmp_path / "pen.png", task=DrawingTask())
    assert p.read_bytes().startswith(PNG)
    assert not list(tmp_path.rglob(".*.tmp"))
    with pytest.raises(ValueError, match="labels"):
        plots.plot_joints([auto], [], tmp_path / "x.png")
