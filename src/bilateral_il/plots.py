"""Matplotlib figures shared by teleop, run, plot and the report.

Every function takes a list of episode records (``dict[str, np.ndarray]``, keys from
:data:`bilateral_il.signals.COLUMNS`, ``(T, k)`` arrays at 1 kHz) with one label each,
writes one PNG atomically and returns its path. Figures are made with
:class:`matplotlib.figure.Figure` (the Agg renderer, no pyplot and no global backend
change), so they are safe in scripts, tests and worker threads.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from bilateral_il.io import atomic_path
from bilateral_il.signals import CONTROL_PERIOD_S, TAU, THETA
from bilateral_il.task import DrawingTask

MASTER = "action"
SLAVE = "observation.state"
COMMAND = "command.state"
DPI = 110

#: Line style per robot signal; the colour tells the trial.
STYLES = {
    SLAVE: {"linestyle": "-", "linewidth": 1.2},
    MASTER: {"linestyle": ":", "linewidth": 1.6},
    COMMAND: {"linestyle": "--", "linewidth": 1.0},
}
SHORT = {SLAVE: "slave S", MASTER: "master M", COMMAND: "command"}


def _check(records: Sequence[dict], labels: Sequence[str]) -> None:
    if len(records) != len(labels):
        raise ValueError(f"{len(records)} records but {len(labels)} labels")


def _time(values: np.ndarray) -> np.ndarray:
    return np.arange(len(values)) * CONTROL_PERIOD_S


def _colour(i: int) -> str:
    return f"C{i % 10}"


def _save(fig: Figure, path: str | os.PathLike[str]) -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=DPI)
    return path


def _state_lines(
    axes: np.ndarray,
    records: Sequence[dict],
    labels: Sequence[str],
    joints: Sequence[int],
) -> None:
    """Draw θ (row 0) and τ (row 1) of each joint in ``joints`` (one column each)."""
    for i, (rec, label) in enumerate(zip(records, labels, strict=True)):
        for key in (MASTER, SLAVE, COMMAND):
            if key not in rec:
                continue
            values = np.asarray(rec[key])
            t = _time(values)
            for col, j in enumerate(joints):
                for row, part in enumerate((THETA, TAU)):
                    ch = np.arange(9)[part][j]
                    axes[row, col].plot(
                        t,
                        values[:, ch],
                        color=_colour(i),
                        label=f"{label} {SHORT[key]}",
                        **STYLES[key],
                    )
    for col, j in enumerate(joints):
        axes[0, col].set_ylabel(f"θ{j + 1} [rad]")
        axes[1, col].set_ylabel(f"τ{j + 1} [N m]")
        axes[1, col].set_xlabel("time [s]")
        for row in (0, 1):
            axes[row, col].grid(True, alpha=0.3)


def _legend(fig: Figure, ax) -> None:
    handles, names = ax.get_legend_handles_labels()
    if handles:
        ncol = min(len(handles), 4)
        fig.legend(handles, names, loc="outside lower center", ncol=ncol, fontsize=8)


def plot_joints(
    records: list[dict], labels: list[str], path: str | os.PathLike[str], title: str = ""
) -> Path:
    """θ1..3 and τ1..3 over time of master (``action``, dotted; skipped if absent), slave
    (``observation.state``, solid) and ``command.state`` (dashed, if present); one colour per
    record.

    Parameters
    ----------
    records : list of dict
        Episode records; time is ``frame * 0.001`` s.
    labels : list of str
        One legend label per record.
    path : path-like
        PNG to write (atomically).
    title : str
        Figure title.

    Returns
    -------
    Path
        ``path``.
    """
    _check(records, labels)
    n_lines = sum(k in r for r in records for k in (MASTER, SLAVE, COMMAND))
    fig = Figure(figsize=(13, 6.5 + 0.2 * ((n_lines + 3) // 4)), layout="constrained")
    axes = np.array(fig.subplots(2, 3, sharex=True, squeeze=False))
    _state_lines(axes, records, labels, joints=(0, 1, 2))
    fig.suptitle(title or "joint angles θ and reaction torques τ")
    _legend(fig, axes[0, 0])
    return _save(fig, path)


def plot_theta1_tau1(
    records: list[dict], labels: list[str], path: str | os.PathLike[str], title: str = ""
) -> Path:
    """θ1 and τ1 over time of master (dotted) and slave (solid), as the paper's figures.

    Parameters
    ----------
    records, labels, path, title
        As for :func:`plot_joints`.

    Returns
    -------
    Path
        ``path``.
    """
    _check(records, labels)
    slim = [{k: r[k] for k in (MASTER, SLAVE) if k in r} for r in records]
    n_lines = sum(len(r) for r in slim)
    fig = Figure(figsize=(9, 6 + 0.2 * ((n_lines + 3) // 4)), layout="constrained")
    axes = np.array(fig.subplots(2, 1, sharex=True, squeeze=False))
    _state_lines(axes, slim, labels, joints=(0,))
    fig.suptitle(title or "θ1 and τ1 of master and slave")
    _legend(fig, axes[0, 0])
    return _save(fig, path)


def plot_pen_trace(
    records: list[dict],
    labels: list[str],
    path: str | os.PathLike[str],
    task: DrawingTask | None = None,
    title: str = "",
) -> Path:
    """Pen-tip traces (``truth.pen_tip_m`` x, y) on the paper, seen from above, with A and B.

    Solid where the pen touches the paper (``truth.contact_force_n`` above
    ``task.contact_force_min_n``), faint dotted in the air; one colour per record. The
    circles around A and B have the radius ``task.pass_tolerance_m``.

    Parameters
    ----------
    records, labels, path, title
        As for :func:`plot_joints`; records without ``truth.pen_tip_m`` are skipped.
    task : DrawingTask, optional
        Where A and B are; ``DrawingTask()`` by default.

    Returns
    -------
    Path
        ``path``.
    """
    _check(records, labels)
    task = task or DrawingTask()
    fig = Figure(figsize=(9, 6), layout="constrained")
    ax = fig.subplots()
    drawn = 0
    for i, (rec, label) in enumerate(zip(records, labels, strict=True)):
        if "truth.pen_tip_m" not in rec:
            continue
        tip = np.asarray(rec["truth.pen_tip_m"])
        x, y = tip[:, 0], tip[:, 1]
        if "truth.contact_force_n" in rec:
            touch = np.asarray(rec["truth.contact_force_n"]).reshape(-1) > task.contact_force_min_n
        else:
            touch = np.ones(len(x), dtype=bool)
        # plot y horizontally (+y to the left) and x upward: the desk seen from above
        lab = f"{label} ({touch.mean():.0%} of time in contact)"
        on = dict(color=_colour(i), linewidth=1.3, label=lab)
        ax.plot(np.where(touch, y, np.nan), np.where(touch, x, np.nan), "-", **on)
        off = dict(color=_colour(i), linewidth=0.8, alpha=0.45)
        ax.plot(np.where(touch, np.nan, y), np.where(touch, np.nan, x), ":", **off)
        drawn += 1
    yaw = np.linspace(task.yaw_b_rad - 0.25, task.yaw_a_rad + 0.25, 200)
    arc = dict(color="0.6", linewidth=0.8, label=f"arc r = {task.arc_radius_m * 1000:g} mm")
    ax.plot(task.arc_radius_m * np.sin(yaw), task.arc_radius_m * np.cos(yaw), "--", **arc)
    for name, (px, py) in (("A", task.point_a_m), ("B", task.point_b_m)):
        ax.plot(py, px, marker="x", color="k", markersize=9, markeredgewidth=2, linestyle="")
        ring = np.linspace(0, 2 * np.pi, 64)
        r = task.pass_tolerance_m
        ax.plot(py + r * np.cos(ring), px + r * np.sin(ring), color="k", linewidth=0.8)
        ax.annotate(name, (py, px), xytext=(8, 8), textcoords="offset points", fontsize=13)
    if not drawn:
        note = "no truth.pen_tip_m in these records"
        ax.text(0.5, 0.5, note, transform=ax.transAxes, ha="center", va="center")
    ax.set_aspect("equal", adjustable="datalim")
    ax.invert_xaxis()
    ax.set_xlabel("y [m]  (+y to the left)")
    ax.set_ylabel("x [m]  (forward)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    ax.set_title(title or "pen trace on the paper (solid: in contact)")
    return _save(fig, path)


def _drawing_cycles(record: dict, task: DrawingTask) -> np.ndarray:
    """Whole cycles of ``truth.theta_s`` from the first touchdown, θ2 and θ3 about each cycle's
    mean (as the fidelity comparison has them): ``(C, CYCLE_POINTS, 3)``."""
    from bilateral_il.evaluation.fidelity import CYCLE_POINTS, cycles
    from bilateral_il.evaluation.metrics import first_touchdown_index

    if "truth.theta_s" not in record:
        return np.zeros((0, CYCLE_POINTS, 3))
    theta = np.asarray(record["truth.theta_s"], dtype=np.float64)
    td = first_touchdown_index(record, task) if "truth.contact_force_n" in record else 0
    if td is None:
        return np.zeros((0, CYCLE_POINTS, 3))
    cyc = cycles(theta[td:])
    if len(cyc):
        cyc[..., 1:] -= cyc[..., 1:].mean(axis=-2, keepdims=True)
    return cyc


def plot_cycles(
    run_records: Sequence[dict],
    labels: Sequence[str],
    reference_cycle: np.ndarray | None,
    demo_records: Sequence[dict] | None,
    path: str | os.PathLike[str],
    title: str = "",
    task: DrawingTask | None = None,
) -> Path:
    """θ1, θ2, θ3 over the normalised cycle phase: demonstrations against autonomous runs.

    Every whole cycle from the first touchdown on (cut where θ1 rises through its median,
    :func:`bilateral_il.evaluation.fidelity.cycles` on ``truth.theta_s``): the demonstrated
    cycles thin grey, their mean black, each run's cycles thin in its colour with their mean
    dashed. θ2 and θ3 are drawn about each cycle's mean (their level follows the paper height),
    as the strict rule's cycle RMS compares them; θ1 as is.

    Parameters
    ----------
    run_records, labels
        Autonomous runs and one legend label each.
    reference_cycle : ndarray, shape (P, 3), optional
        The demonstrations' mean cycle (``Reference.cycle_array``); None or empty: the mean
        of the cycles of ``demo_records``.
    demo_records : list of dict, optional
        Demonstrations at the reference height (drawn grey).
    path, title
        PNG to write (atomically) and the figure title.
    task : DrawingTask, optional
        Contact threshold for the touchdown; ``DrawingTask()`` by default.

    Returns
    -------
    Path
        ``path``.
    """
    _check(run_records, labels)
    task = task or DrawingTask()
    fig = Figure(figsize=(9, 8), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    demo_cycles = [c for c in (_drawing_cycles(r, task) for r in (demo_records or ())) if len(c)]
    n_demo = sum(len(c) for c in demo_cycles)
    for k, cyc in enumerate(demo_cycles):
        phase = np.linspace(0.0, 1.0, cyc.shape[1])
        for ci, c in enumerate(cyc):
            for j, ax in enumerate(axes):
                first = k == 0 and ci == 0 and j == 0
                ax.plot(phase, c[:, j], color="0.6", linewidth=0.5, alpha=0.5,
                        label=f"demonstrated cycles ({n_demo})" if first else None)  # fmt: skip
    ref = None if reference_cycle is None else np.asarray(reference_cycle, dtype=np.float64).reshape(-1, 3)
    if (ref is None or not len(ref)) and demo_cycles:
        ref = np.concatenate(demo_cycles).mean(axis=0)
    if ref is not None and len(ref):
        phase = np.linspace(0.0, 1.0, len(ref))
        for j, ax in enumerate(axes):
            ax.plot(phase, ref[:, j], color="black", linewidth=2.2,
                    label="demonstrations' mean cycle" if j == 0 else None)  # fmt: skip
    for i, (rec, label) in enumerate(zip(run_records, labels, strict=True)):
        cyc = _drawing_cycles(rec, task)
        if not len(cyc):
            axes[0].plot([], [], color=_colour(i), label=f"{label} (no whole cycle)")
            continue
        phase = np.linspace(0.0, 1.0, cyc.shape[1])
        for ci, c in enumerate(cyc):
            for j, ax in enumerate(axes):
                ax.plot(phase, c[:, j], color=_colour(i), linewidth=0.7, alpha=0.45,
                        label=f"{label} ({len(cyc)} cycles)" if ci == 0 and j == 0 else None)  # fmt: skip
        mean = cyc.mean(axis=0)
        for j, ax in enumerate(axes):
            ax.plot(phase, mean[:, j], color=_colour(i), linewidth=1.8, linestyle="--")
    if not any(line.get_xydata().size for ax in axes for line in ax.get_lines()):
        for ax in axes:
            ax.text(0.5, 0.5, "no whole cycle in these records", ha="center", va="center",
                    transform=ax.transAxes, color="0.4")  # fmt: skip
    axes[0].set_ylabel("θ1 [rad]")
    axes[1].set_ylabel("θ2 − cycle mean [rad]")
    axes[2].set_ylabel("θ3 − cycle mean [rad]")
    axes[2].set_xlabel("cycle phase (0 and 1: θ1 rising through its median)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.set_xlim(0.0, 1.0)
    fig.suptitle(title or "cycles of the slave's joint angles")
    _legend(fig, axes[0])
    return _save(fig, path)
