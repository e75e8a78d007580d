"""The task interface: what a task adds to the world, what varies, who demonstrates, who judges.

A :class:`Task` gathers, for one thing a researcher wants the pair to do, every piece the
pipeline used to take from the paper's arcs (docs/tasks.md):

- **the world**: :meth:`Task.geometry` (the marked points and the contact threshold the
  judge and the operator use) and :meth:`Task.sim_config` (the paper's physical properties:
  contact stiffness, friction, ...), applied over the user's ``--sim-option`` values;
- **the conditions** that vary over the train, dev and test protocols
  (:meth:`Task.heights_mm`, paper heights; :meth:`Task.protocol`, the heights with the
  protocol's run seeds, which stay the same for every task: DESIGN.md §9);
- **the demonstrator**: :meth:`Task.operator_config`, the virtual operator's ranges for
  this task (the user's ``--operator-option`` values go over it);
- **the references** drawn from the demonstrations (:meth:`Task.references`) and **the
  judge** (:meth:`Task.judge`: strict and loose success from ground truth and the task's
  own fidelity figures, with the failed criteria named in ``reason``), and the summary of
  a demonstration (:meth:`Task.summarize`).

Tasks are chosen by name (``--task NAME``) from :data:`TASKS`; a package adds its own under
the entry-point group ``bilateral_il.tasks`` (``name = "module:TaskClass"``), loaded the
first time a name is looked up. A dataset records its task (``meta/info.json``
``bilateral_il.task``, and the description in ``meta/tasks.parquet``); a checkpoint records
the task it learned (``config.json`` ``task``), and ``run`` and ``evaluate`` refuse another.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import numpy as np

from bilateral_il.errors import UserError
from bilateral_il.registry import Registry

#: The entry-point group through which other packages register tasks.
ENTRY_POINT_GROUP = "bilateral_il.tasks"
#: The task of datasets and checkpoints that record none (everything before the interface).
DEFAULT_TASK = "arcs"
SPLITS = ("train", "dev", "test")


class Task:
    """One task of the bilateral pair. Subclass it, set the class attributes, override hooks.

    The defaults are the paper's arcs (:class:`~bilateral_il.tasks.arcs.ArcsTask` changes
    nothing), so a task that draws on paper at other points or heights only sets
    :attr:`train_heights_mm`, ... and :meth:`geometry` / :meth:`operator_config`.
    """

    #: Registry name (``--task NAME``): lower case, digits, ``-`` and ``_``.
    name: ClassVar[str] = ""
    #: What the operator is asked to do: the LeRobot task string of every episode.
    description: ClassVar[str] = ""
    #: Paper heights of the demonstrations (collect's default ``--heights-mm``).
    train_heights_mm: ClassVar[tuple[float, ...]] = ()
    #: Paper heights of the dev protocol (every choice is made here).
    dev_heights_mm: ClassVar[tuple[float, ...]] = ()
    #: Paper heights of the test protocol (tables only; no choice looks at them).
    test_heights_mm: ClassVar[tuple[float, ...]] = ()
    #: Surfaces under the pen per split (:data:`~bilateral_il.task.SURFACES`; None: the paper
    #: on the desk): each split's conditions are its heights × its surfaces.
    train_surfaces: ClassVar[tuple[str | None, ...]] = (None,)
    dev_surfaces: ClassVar[tuple[str | None, ...]] = (None,)
    test_surfaces: ClassVar[tuple[str | None, ...]] = (None,)
    #: Height schedules of ``reproduce``'s sudden-change runs (``"45,31@6"``: 45 mm, then
    #: 31 mm from 6 s); none by default.
    sudden_schedules: ClassVar[tuple[str, ...]] = ()
    #: What a successful demonstration does, for collect's summary ("... meet every 4ch goal
    #: and pass A and B").
    success_text: ClassVar[str] = "pass A and B"
    #: The judge's fidelity figures ``evaluate`` prints (median per cell): (header, key of
    #: the rows' ``fidelity``).
    summary_columns: ClassVar[tuple[tuple[str, str], ...]] = (
        ("amp", "theta1_amplitude_ratio"),
        ("period", "theta1_period_ratio"),
        ("strokes", "stroke_ratio"),
    )
    #: The strict and loose rules in words (the report's introduction for tasks other than
    #: the arcs, whose report is the paper's), the loose rule in a few words, and the
    #: report's fidelity columns (key of the rows' ``fidelity``, header, digits).
    rule_text: ClassVar[str] = ""
    loose_text: ClassVar[str] = "passes A and B"
    fidelity_columns: ClassVar[tuple[tuple[str, str, int], ...]] = (
        ("theta1_amplitude_ratio", "θ1 amplitude ratio", 2),
        ("theta1_period_ratio", "θ1 period ratio", 2),
        ("stroke_ratio", "stroke ratio", 2),
        ("force_mean_n", "mean force (N)", 2),
        ("cycle_rms_rad", "cycle RMS (rad)", 3),
    )

    # -- the world ---------------------------------------------------------------------------
    def geometry(self):
        """The :class:`~bilateral_il.task.DrawingTask` (points, tolerance, contact threshold)."""
        from bilateral_il.task import DrawingTask

        return DrawingTask()

    def sim_config(self, base):
        """The :class:`~bilateral_il.sim.world.SimConfig` of this task's world, given ``base``.

        ``base`` holds the user's ``--sim-option`` values; a task with other physical
        properties (a softer surface, more friction) returns ``dataclasses.replace(base, ...)``
        for the fields the user left at their defaults. The arcs return ``base``.
        """
        return base

    # -- the demonstrator --------------------------------------------------------------------
    def operator_config(self):
        """The virtual operator's :class:`~bilateral_il.operator.virtual_operator.OperatorConfig`."""
        from bilateral_il.operator.virtual_operator import OperatorConfig

        return OperatorConfig()

    # -- conditions --------------------------------------------------------------------------
    def heights_mm(self, split: str) -> tuple[float, ...]:
        """Paper heights of ``split`` ("train", "dev" or "test")."""
        if split not in SPLITS:
            raise UserError(f"unknown split {split!r}; choose one of {', '.join(SPLITS)}")
        return tuple(getattr(self, f"{split}_heights_mm"))

    def surfaces(self, split: str) -> tuple[str | None, ...]:
        """Surfaces of ``split`` (None: the paper on the desk)."""
        self.heights_mm(split)  # the split's check
        return tuple(getattr(self, f"{split}_surfaces"))

    def conditions(self, split: str) -> list:
        """``split``'s conditions: a :class:`~bilateral_il.task.HeightSchedule` per height × surface."""
        from bilateral_il.task import HeightSchedule

        return [HeightSchedule.constant(h, sf) for h in self.heights_mm(split) for sf in self.surfaces(split)]

    def protocol(self, name: str):
        """The dev or test :class:`~bilateral_il.evaluation.protocols.Protocol` of this task."""
        from bilateral_il.evaluation.protocols import PROTOCOLS, Protocol

        if name not in PROTOCOLS:
            raise UserError(f"unknown protocol {name!r}; choose one of {', '.join(sorted(PROTOCOLS))}")
        return Protocol(name, self.heights_mm(name), PROTOCOLS[name].seed0, self.surfaces(name))

    # -- references and judge ----------------------------------------------------------------
    def references(self, episodes: Sequence[Any]) -> dict[str, dict] | None:
        """The demonstrations' references per training height (None without ground truth)."""
        from bilateral_il.evaluation.fidelity import arc_references

        return arc_references(episodes, self.geometry())

    def reference_from_dict(self, d: Mapping[str, Any]):
        """One stored reference (a value of ``config.json`` ``references``) as the judge takes
        it; ValueError, TypeError or KeyError if it is not one (the checkpoint says so in one
        line). The arcs: a :class:`~bilateral_il.evaluation.fidelity.Reference`."""
        from bilateral_il.errors import is_finite_number
        from bilateral_il.evaluation.fidelity import Reference

        if not isinstance(d, Mapping):
            raise TypeError("a reference is an object")
        ref = Reference.from_dict(d)
        if not all(is_finite_number(v) for k, v in d.items() if k != "cycle" and v is not None):
            raise ValueError("reference figures must be finite numbers")
        cycle = d.get("cycle", [])
        if not (isinstance(cycle, list) and all(isinstance(p, list) and len(p) == 3 for p in cycle)
                and all(is_finite_number(v) for p in cycle for v in p)):  # fmt: skip
            raise ValueError("cycle must be a list of finite (θ1, θ2, θ3) triples")
        return ref

    def summarize(self, record: Mapping[str, Any]) -> dict:
        """A demonstration's summary (the bilateral goals, success, closest approaches)."""
        from bilateral_il.evaluation.demonstrations import summarize

        return summarize(record, self.geometry())

    # -- for a task with a judge of its own (the letter's and the wipe's shape) -------------
    def references_per_height(self, episodes: Sequence[Any], reference) -> dict[str, dict] | None:
        """``{"h": reference(records, h)}`` over the episodes with ground truth, by paper height;
        None when none has it. ``reference`` raises ValueError where no demonstration touched."""
        need = ("truth.contact_force_n", "truth.pen_tip_m")
        usable = [e for e in episodes if all(c in e.columns for c in need) and "paper_height_mm" in e.meta]
        if not usable:
            return None
        groups: dict[float, list] = {}
        for e in usable:
            groups.setdefault(round(float(e.meta["paper_height_mm"]), 6), []).append(e.columns)
        try:
            return {f"{h:g}": reference(recs, h) for h, recs in sorted(groups.items())}
        except ValueError as exc:
            raise UserError(f"{exc}: the {self.name} task's strict rule has no reference there") from None

    def summary_with(self, record: Mapping[str, Any], judgement: Mapping[str, Any], key: str) -> dict:
        """The arcs' summary of a demonstration (its 4ch goals) with ``judgement``'s loose verdict
        as its success and its figures under ``key``."""
        out = Task.summarize(self, record)
        goals = all(out["goals_met"].values())
        out.update(success=judgement["success"], reason=judgement["reason"], passes_a=0, passes_b=0,
                   strokes=0, all_goals_met=bool(goals and judgement["success"]))  # fmt: skip
        out[key] = judgement["fidelity"]
        return out

    def judged_run(self, result, references, judge) -> dict:
        """:func:`~bilateral_il.evaluation.runs.run_metrics` (variances, amplitudes) with the
        verdicts of ``judge(record, reference, stop_reason, end)`` against the reference of the
        training height nearest to the run's."""
        from bilateral_il.evaluation.runs import run_metrics, stop_index

        out = run_metrics(result, self.geometry(), None)
        ref = None
        if references:
            height = float(result.meta.get("paper_height_mm", float("nan")))
            ref = references[min(references, key=lambda h: (abs(float(h) - height), float(h)))]
        out.update(json_safe(judge(result.record, ref, result.stop_reason, stop_index(result))))
        return out

    def progress_text(self, summary: Mapping[str, Any]) -> str:
        """The task's figure in collect's line per demonstration (the arcs: A and B passes)."""
        return f"A/B passes {summary['passes_a']}/{summary['passes_b']}"

    def judge(self, result, references=None) -> dict:
        """Strict and loose success of an autonomous run, its fidelity and variances."""
        from bilateral_il.evaluation.runs import run_metrics

        return run_metrics(result, self.geometry(), references)

    def margin(self, row: Mapping[str, Any]) -> float | None:
        """How far inside the strict rule one judged run drew, in [−1, 1] (0: on a threshold,
        < 0: failed; :mod:`~bilateral_il.evaluation.margins`), or None where the task defines
        none. The arcs' criteria are the default judge's; a task with its own :meth:`judge`
        has no margin unless it overrides this (checkpoint selection then counts strict
        successes only)."""
        if type(self).judge is not Task.judge:
            return None
        from bilateral_il.evaluation.margins import run_margin

        return run_margin(row)

    def to_dict(self) -> dict:
        """What a dataset and a checkpoint record of the task."""
        return {"name": self.name, "description": self.description}

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


def json_safe(value: Any) -> Any:
    """``value`` with every non-finite float (a figure a run did not define: the mean force of
    a run that never touched) as None, the results' convention, so that ``results.json``
    stays valid JSON whatever a task's judge returns."""
    if isinstance(value, Mapping):
        return {k: json_safe(v) for k, v in value.items()}
    if type(value) in (list, tuple):  # (not a named tuple's own constructor)
        return type(value)(json_safe(v) for v in value)
    if isinstance(value, float | np.floating) and not np.isfinite(value):
        return None
    return value


def replace_options(config, options: Mapping[str, Any]):
    """``config`` with the user's option values (one line, UserError, for a bad value)."""
    if not options:
        return config
    try:
        return dataclasses.replace(config, **options)
    except (TypeError, ValueError, OverflowError) as exc:
        raise UserError(f"{type(config).__name__} options {dict(options)}: {exc}") from None


class _TaskRegistry(Registry[type]):
    """The task registry: built-in tasks, then the entry points of installed packages."""

    def __init__(self) -> None:
        super().__init__("task")
        self._loaded = False

    def _load_entry_points(self) -> None:
        if self._loaded:
            return
        self._loaded = True
        from importlib.metadata import entry_points

        for ep in entry_points(group=ENTRY_POINT_GROUP):
            if ep.name in self._items:
                continue  # a built-in name is never replaced by a plugin
            try:
                cls = ep.load()
            except Exception as exc:  # a broken plugin must not break the built-in tasks
                raise UserError(f"task {ep.name!r} from entry point {ep.value!r} cannot be loaded: "
                                f"{type(exc).__name__}: {exc}") from None  # fmt: skip
            check_task_class(cls, ep.name)
            self._items[ep.name] = cls

    def get(self, name: str) -> type:
        if name not in self._items:
            self._load_entry_points()
        return super().get(name)

    def names(self) -> list[str]:
        self._load_entry_points()
        return super().names()

    def __contains__(self, name: str) -> bool:
        if name not in self._items:
            self._load_entry_points()
        return name in self._items


TASKS = _TaskRegistry()


def check_task_class(cls: Any, name: str) -> None:
    """Refuse (one line) a registered object that is not a usable :class:`Task` subclass."""
    if not (isinstance(cls, type) and issubclass(cls, Task)):
        raise UserError(f"task {name!r} is {cls!r}, not a bilateral_il.tasks.Task subclass")
    if cls.name != name:
        raise UserError(f"task class {cls.__name__} is registered as {name!r} but names itself {cls.name!r}")
    if not isinstance(cls.description, str) or not cls.description:
        raise UserError(f"task {name!r} needs a description (the task string of its episodes)")
    from bilateral_il.task import check_height_mm

    for split in SPLITS:
        heights = getattr(cls, f"{split}_heights_mm")
        if not heights:
            raise UserError(f"task {name!r} has no {split} heights")
        for h in heights:
            check_height_mm(h)
        from bilateral_il.task import SURFACES

        for sf in getattr(cls, f"{split}_surfaces"):
            if sf is not None and sf not in SURFACES:
                raise UserError(
                    f"task {name!r}: unknown {split} surface {sf!r}; choose among {', '.join(SURFACES)}"
                )


def register_task(cls: type) -> type:
    """Class decorator: register a :class:`Task` subclass under its :attr:`Task.name`."""
    check_task_class(cls, cls.name)
    return TASKS.register(cls.name)(cls)


def get_task(name: str | None = None) -> Task:
    """The task called ``name`` (default :data:`DEFAULT_TASK`); unknown names are one line."""
    return TASKS.get(name or DEFAULT_TASK)()


def task_names() -> list[str]:
    """Every task name, built-in and from installed packages."""
    return TASKS.names()


def task_of_checkpoint(config: Mapping[str, Any], where: Any = "checkpoint") -> str:
    """The task name a checkpoint's ``config.json`` records (older checkpoints: the arcs)."""
    block = config.get("task")
    if block is None:
        return DEFAULT_TASK
    name = block.get("name") if isinstance(block, dict) else None
    if not isinstance(name, str) or not name:
        raise UserError(f"{where}: config.json 'task' must be {{'name': ..., 'description': ...}}, "
                        f"got {block!r}")  # fmt: skip
    return name


def references_of(config: Mapping[str, Any], where: Any = "checkpoint") -> dict[float, Any]:
    """A checkpoint's ``references`` by paper height (mm), as its task's judge takes them."""
    raw = config.get("references") or {}
    task = get_task(task_of_checkpoint(config, where))
    return {float(h): task.reference_from_dict(d) for h, d in raw.items()}


def check_same_task(requested: str | None, learned: str, model: Any) -> str:
    """The task to run: the checkpoint's, or ``requested`` if it is the same (else one line)."""
    if requested is not None and requested != learned:
        raise UserError(f"{model} learned task {learned!r}; it cannot run task {requested!r} "
                        f"(train a model on {requested!r} demonstrations)")  # fmt: skip
    return learned
