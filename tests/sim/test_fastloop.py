"""The compiled teleop loop equals the Python reference, env by env, bit for bit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from bilateral_il.operator.virtual_operator import OperatorConfig
from bilateral_il.sim import fastloop
from bilateral_il.sim.world import SimConfig
from bilateral_il.task import HeightSchedule
from bilateral_il.teleop.loop import TeleopSettings, run_teleop

try:
    fastloop.library()
    HAVE_C = True
except OSError:  # no C compiler: the Python path runs everywhere
    HAVE_C = False
needs_c = pytest.mark.skipif(not HAVE_C, reason="no C compiler for the compiled loop")

# 2.2 s covers descent, touchdown (about 1.2-1.6 s), settling and the start of the swing
SETTINGS = TeleopSettings(duration_s=2.2)


def _assert_records_equal(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for name in a:
        assert a[name].shape == b[name].shape, name
        assert np.array_equal(a[name], b[name]), f"{name}: max |diff| {np.nanmax(np.abs(a[name] - b[name]))}"


@needs_c
def test_compiled_batch_equals_python_loop_for_each_env_alone():
    """Three envs (a height change in one) in C, each equal to the Python loop run alone."""
    schedules = [HeightSchedule.constant(19.0), HeightSchedule.parse("45,40@1.8"),
                 HeightSchedule.constant(70.0)]  # fmt: skip
    seeds = [3, 11, 5]
    records, metas = run_teleop(schedules, seeds, SETTINGS, engine="c", threads=2)
    for i in range(3):
        ref, ref_meta = run_teleop([schedules[i]], [seeds[i]], SETTINGS, engine="python")
        _assert_records_equal(records[i], ref[0])
        assert metas[i] == ref_meta[0]
        # the pen really touched, so the contact and constraint paths were compared too
        assert records[i]["truth.contact_force_n"].max() > 0.3
    assert records[1]["truth.paper_height_m"][-1, 0] == pytest.approx(0.040)


@needs_c
def test_a_trial_does_not_depend_on_its_batch():
    """The same seed alone and inside a batch of four: identical records (docs/performance.md)."""
    s = dataclasses.replace(SETTINGS, duration_s=1.6)
    alone, _ = run_teleop([HeightSchedule.constant(45.0)], [7], s, engine="c")
    batch, _ = run_teleop([HeightSchedule.constant(h) for h in (31.0, 45.0, 45.0, 55.0)], [1, 2, 7, 9], s,
                          engine="c", threads=1)  # fmt: skip
    _assert_records_equal(alone[0], batch[2])
    assert not np.array_equal(batch[1]["truth.theta_s"], batch[2]["truth.theta_s"])  # other seeds differ


def test_unsupported_options_take_the_python_path():
    human = dataclasses.replace(SETTINGS, duration_s=0.05, operator=OperatorConfig(modulation_frac=0.1))
    assert "human" in fastloop.unsupported_reason(human, [HeightSchedule.constant(45.0)])
    with pytest.raises(ValueError, match="compiled loop"):
        run_teleop([HeightSchedule.constant(45.0)], [0], human, engine="c")
    records, _ = run_teleop([HeightSchedule.constant(45.0)], [0], human)  # auto: Python
    assert records[0]["observation.state"].shape == (50, 9)


def test_a_config_field_the_compiled_loop_does_not_know_is_refused(monkeypatch):
    """A field added later (e.g. a link delay) sends a run to the Python path unless at its default."""
    known = dict(fastloop._KNOWN)
    known[SimConfig] = known[SimConfig] - {"encoder_noise_rad"}
    monkeypatch.setattr(fastloop, "_KNOWN", known)
    s = dataclasses.replace(SETTINGS, sim=SimConfig(encoder_noise_rad=1e-4))
    assert "encoder_noise_rad" in fastloop.unsupported_reason(s, [HeightSchedule.constant(45.0)])


def test_height_events_follow_the_python_rule():
    sched = [HeightSchedule.parse("45,31@0.0105,40@0.02"), HeightSchedule.constant(19.0)]
    steps, heights = fastloop.height_events(sched, 30)
    assert steps.tolist() == [11, 20]  # the first step whose time reaches the change
    assert heights[:, 0] == pytest.approx([0.031, 0.040])
    assert heights[:, 1] == pytest.approx([0.019, 0.019])
    # two changes inside one period: one per step, each to the height of that step's time
    steps, heights = fastloop.height_events([HeightSchedule.parse("45,31@0.0105,40@0.0106")], 30)
    assert steps.tolist() == [11, 12] and heights[:, 0] == pytest.approx([0.040, 0.040])


@dataclasses.dataclass
class _SettingsWithDelay(TeleopSettings):
    link_delay_ms: float = 0.0


def test_a_settings_option_added_later_takes_the_python_path_unless_off():
    sched = [HeightSchedule.constant(45.0)]
    assert "link_delay_ms" in fastloop.unsupported_reason(_SettingsWithDelay(link_delay_ms=2.0), sched)
    if HAVE_C:
        assert fastloop.unsupported_reason(_SettingsWithDelay(), sched) is None


@needs_c
@pytest.mark.parametrize("sim", [SimConfig(mismatch=2.0, cone="pyramidal"), SimConfig(mismatch=0.0)])
def test_compiled_loop_follows_the_model_error_and_the_friction_cone(sim):
    """Per-role true Coulomb friction (mismatch) and the cone's contact-force rule, in C too."""
    settings = dataclasses.replace(SETTINGS, sim=sim)
    (a,), _ = run_teleop([HeightSchedule.constant(45.0)], [3], settings, engine="c")
    (b,), _ = run_teleop([HeightSchedule.constant(45.0)], [3], settings, engine="python")
    assert np.nanmax(a["truth.contact_force_n"]) > 0.3  # the pen is on the paper
    _assert_records_equal(a, b)


@needs_c
def test_the_wipes_operator_runs_compiled_and_equals_the_python_loop():
    """The wipe's demonstrator (the arcs' with a radial sweep) on the compiled loop, bit for bit.

    A run long enough for the sweep to move the radius (it grows in over its first 4 s period
    after touchdown); the letter's own demonstrator still takes the Python path.
    """
    from bilateral_il.tasks import get_task

    s = TeleopSettings.for_task(get_task("wipe"), duration_s=4.5)
    assert fastloop.unsupported_reason(s, [HeightSchedule.constant(45.0)]) is None
    schedules, seeds = [HeightSchedule.constant(45.0), HeightSchedule.constant(25.0, "sponge")], [4, 9]
    records, metas = run_teleop(schedules, seeds, s, engine="c", threads=2)
    ref, ref_metas = run_teleop(schedules, seeds, s, engine="python")
    for i in range(2):
        _assert_records_equal(records[i], ref[i])
    assert metas == ref_metas
    # the sweep moved the pen radially (by about 5 mm at the end, 2.7 s into drawing): the
    # arcs' operator on the same seed (the same draws) keeps to its arc
    arcs = dataclasses.replace(s, operator=OperatorConfig(**{
        f.name: getattr(s.operator, f.name) for f in dataclasses.fields(OperatorConfig)}))  # fmt: skip
    plain, _ = run_teleop(schedules[:1], seeds[:1], arcs, engine="c")
    r_wipe = np.hypot(*records[0]["truth.pen_tip_m"][:, :2].T)
    r_arcs = np.hypot(*plain[0]["truth.pen_tip_m"][:, :2].T)
    assert np.abs(r_wipe - r_arcs)[:1000].max() < 1e-4  # before touchdown: the same hand
    assert np.abs(r_wipe - r_arcs)[-300:].min() > 0.002
    letter = TeleopSettings.for_task(get_task("letter"), duration_s=1.0)
    assert "operator" in fastloop.unsupported_reason(letter, [HeightSchedule.constant(45.0)])
