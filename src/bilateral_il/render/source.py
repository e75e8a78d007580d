"""What a video replays: joint angles, paper height and pen contact of one recorded episode.

Three sources hold the same columns (``signals.COLUMNS``): a ``teleop`` output folder
(master and slave), a ``run`` output folder (the slave alone) and an episode of a dataset
(``collect``). The simulator's true angles (``truth.theta_*``) are replayed; where a record
has no ground truth (hardware), the encoder angles of ``observation.state`` / ``action``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bilateral_il import kinematics
from bilateral_il.errors import UserError
from bilateral_il.signals import CONTROL_PERIOD_S
from bilateral_il.task import DrawingTask, HeightSchedule

#: Without a recorded contact force, the pen counts as touching when its tip (the centre of
#: the 1 mm pen-tip sphere of touch_pair.xml) is within this of the paper [m]: the radius
#: and 0.5 mm.
CONTACT_GAP_M = 0.0015


@dataclass
class Replay:
    """One episode as a video shows it (1 kHz frames ``T``)."""

    title: str
    command: str
    """"conv", "fb" (autonomous runs) or "teleop" (4ch bilateral demonstrations)."""
    theta_s: np.ndarray
    """Slave joint angles ``(T, 3)`` [rad]."""
    theta_m: np.ndarray | None
    """Master joint angles ``(T, 3)``, None for autonomous runs (no master)."""
    paper_height_m: np.ndarray
    """``(T,)`` paper top above the desk."""
    pen_xy_m: np.ndarray
    """``(T, 2)`` pen tip on the desk (slave's desk frame)."""
    contact: np.ndarray
    """``(T,)`` bool: the pen touches the paper (ink)."""
    angles: str = "truth"
    """"truth" (simulator) or "encoder" (no ground truth in the record)."""

    @property
    def frames(self) -> int:
        return len(self.theta_s)

    @property
    def duration_s(self) -> float:
        return self.frames * CONTROL_PERIOD_S


def _hold_finite(x: np.ndarray) -> np.ndarray:
    """Rows with a non-finite value replaced by the last finite row (a stopped run's tail)."""
    x = np.array(x, dtype=float)
    bad = ~np.all(np.isfinite(x), axis=1)
    if bad.all():
        raise UserError("the record holds no finite joint angles")
    if bad.any():
        idx = np.where(~bad, np.arange(len(x)), 0)
        np.maximum.accumulate(idx, out=idx)
        first = int(np.argmax(~bad))
        idx[:first] = first
        x = x[idx]
    return x


def replay_from_record(record: dict[str, np.ndarray], meta: dict, title: str,
                       task: DrawingTask | None = None) -> Replay:  # fmt: skip
    """A :class:`Replay` of a record ``{column: (T, k)}`` and its metadata.

    ``task``: the geometry whose contact threshold marks the ink (default: the one the
    record's metadata holds, ``meta["task"]``, as teleop, collect and run write it; else the
    arcs').
    """
    task = task or _recorded_geometry(meta)
    if "truth.theta_s" in record:
        theta_s, angles = record["truth.theta_s"], "truth"
    elif "observation.state" in record:
        theta_s, angles = record["observation.state"][:, :3], "encoder"
    else:
        raise UserError("the record has neither truth.theta_s nor observation.state; nothing to replay")
    theta_s = _hold_finite(theta_s)
    n = len(theta_s)
    if n == 0:
        raise UserError("the record is empty")
    theta_m = None
    if "truth.theta_m" in record:
        theta_m = _hold_finite(record["truth.theta_m"])
    elif "action" in record:
        theta_m = _hold_finite(record["action"][:, :3])
    if "truth.paper_height_m" in record:
        height = _hold_finite(record["truth.paper_height_m"][:, :1])[:, 0]
    elif meta.get("height_schedule") or meta.get("paper_height_mm") is not None:
        sched = HeightSchedule.parse(str(meta.get("height_schedule") or meta["paper_height_mm"]))
        height = np.array([sched.height_m_at(k * CONTROL_PERIOD_S) for k in range(n)])
    else:
        raise UserError("the record holds no paper height (truth.paper_height_m, or paper_height_mm in meta)")
    if "truth.pen_tip_m" in record:
        tip = _hold_finite(record["truth.pen_tip_m"])
    else:
        tip = kinematics.forward(theta_s)
    if "truth.contact_force_n" in record:
        force = np.nan_to_num(record["truth.contact_force_n"][:, 0])
        contact = force > task.contact_force_min_n
    else:
        contact = tip[:, 2] <= height + CONTACT_GAP_M
    command = "teleop" if theta_m is not None else str(meta.get("command", "?"))
    return Replay(title, command, theta_s, theta_m, height, tip[:, :2].copy(), contact, angles)


def _recorded_geometry(meta: dict) -> DrawingTask:
    d = meta.get("task")
    if isinstance(d, dict):
        try:
            return DrawingTask(**d)
        except (TypeError, ValueError, UserError):
            pass  # a damaged block: the arcs' threshold, as for records without one
    return DrawingTask()


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise UserError(f"{path}: cannot read the record ({exc})") from None


def _read_json(path: Path) -> dict:
    if not path.is_file():
        return {}
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise UserError(f"{path}: not valid JSON ({exc})") from None
    return d if isinstance(d, dict) else {}


def load_run_folder(path: str | Path, task: DrawingTask | None = None) -> Replay:
    """A teleop or run output folder (``record.npz``, ``meta.json``, ``summary.json``)."""
    path = Path(path)
    if path.is_file() and path.name.endswith(".npz"):
        path = path.parent
    if not path.exists():
        raise UserError(f"{path}: no such folder")
    rec = path / "record.npz"
    if not rec.is_file():
        inside = sorted(p.parent.name for p in path.glob("*/record.npz"))
        more = " ..." if len(inside) > 4 else ""
        hint = f"; pick one of its runs: {', '.join(inside[:4])}{more}" if inside else ""
        if (path / "meta" / "info.json").is_file():
            hint = f"; it is a dataset: use --dataset {path} --episode K"
        raise UserError(f"{path}: no record.npz here{hint}")
    meta = _read_json(path / "meta.json")
    summary = _read_json(path / "summary.json")
    title = str(summary.get("label") or "")
    if not title and "height_schedule_mm" in summary:  # teleop's summary
        title = f"teleop {summary['height_schedule_mm']} mm, seed {summary.get('seed', '?')}"
    title = title or path.name
    return replay_from_record(_load_npz(rec), meta, title, task)


def load_dataset_episode(root: str | Path, episode: int, task: DrawingTask | None = None) -> Replay:
    """Episode ``episode`` of the dataset at ``root``."""
    from bilateral_il.datasets import load_dataset

    ds = load_dataset(root)
    found = [e for e in ds.episodes if e.index == episode]
    if not found:
        raise UserError(f"--episode {episode}: the dataset has episodes 0..{len(ds.episodes) - 1}")
    ep = found[0]
    h = ep.meta.get("height_schedule") or ep.meta.get("paper_height_mm")
    title = f"episode {ep.index}" + (f", {h} mm" if h is not None else "") + (
        f", seed {ep.meta['seed']}" if "seed" in ep.meta else "")  # fmt: skip
    return replay_from_record(ep.columns, ep.meta, title, task)
