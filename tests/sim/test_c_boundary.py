"""The boundary between Python and the compiled loops (issue 20 item 4): the C side exports its
struct layouts and watchdog codes, and Python checks them field by field and name by name."""

from __future__ import annotations

import ctypes

import numpy as np
import pytest

from bilateral_il.execution.watchdog import StopCode, Watchdog, WatchdogConfig, stop_text
from bilateral_il.sim import fastloop, fastrun
from bilateral_il.sim.world import SimConfig, TouchWorld

try:
    LIB = fastloop.library()
except OSError:
    LIB = None
needs_c = pytest.mark.skipif(LIB is None, reason="no C compiler for the compiled loop")


MIRRORS = [
    ("FlJob", fastloop._Job),
    ("FrJob", fastrun._Job),
    ("FrEnv", fastrun._Env),
    ("Law", fastloop.Law),
    ("WdConfig", fastloop.WdConfig),
    ("WdState", fastloop.WdState),
]


@needs_c
@pytest.mark.parametrize("name, mirror", MIRRORS)
def test_every_mirrored_field_has_the_c_offset_and_size(name, mirror):
    fields, size = fastloop.c_layout(LIB, name)
    assert size == ctypes.sizeof(mirror) and len(fields) == len(mirror._fields_)
    for f in mirror._fields_:
        assert fields[f[0]] == (getattr(mirror, f[0]).offset, getattr(mirror, f[0]).size), f[0]
    fastloop.check_layout(LIB, name, mirror)


@needs_c
def test_a_mirror_that_drifted_from_the_c_struct_is_refused_by_field_name():
    swapped = list(fastrun._Env._fields_)
    swapped[0], swapped[1] = swapped[1], swapped[0]  # same size, other order: sizeof alone would pass
    wrong_type = [(n, ctypes.c_float * 3) if n == "lpf_y" else (n, t) for n, t in fastrun._Env._fields_]
    for fields, culprit in ((swapped, "omega"), (wrong_type, "lpf_y")):
        mirror = type("Drifted", (ctypes.Structure,), {"_fields_": fields})
        with pytest.raises(OSError, match=culprit):
            fastloop.check_layout(LIB, "FrEnv", mirror)


@needs_c
def test_the_c_watchdog_codes_are_the_python_ones():
    fastloop.check_stop_codes(LIB)
    LIB.bil_stop_code_name.restype = ctypes.c_char_p
    assert [LIB.bil_stop_code_name(int(c)).decode() for c in StopCode] == [c.name for c in StopCode]
    assert LIB.bil_stop_code_name(len(StopCode)) is None


def test_stop_texts_are_the_watchdogs_words():
    cfg = WatchdogConfig()
    wd = Watchdog(cfg, 2)
    theta = np.array([[0.0, 0.0, 0.0], [0.0, 9.0, 0.0]])
    reasons = wd.check(theta, np.zeros((2, 3)), np.zeros((2, 3)), command=np.full((2, 9), np.nan))
    assert reasons[0] == stop_text(StopCode.COMMAND, cfg) == "non-finite command"
    wd = Watchdog(cfg, 1)
    reasons = wd.check(theta[1:], np.zeros((1, 3)), np.zeros((1, 3)))
    assert reasons[0] == stop_text(StopCode.OVER, cfg, 1, 9.0) and reasons[0].startswith("joint 2 limit")
    assert stop_text(StopCode.NONE, cfg) == ""


def test_the_world_gives_the_noise_its_encoders_add():
    cfg = SimConfig(encoder_noise_rad=1e-3)  # large, so the quantisation does not hide it
    a, b = TouchWorld(1, cfg), TouchWorld(1, cfg)
    theta = np.array([[0.1, 0.8, -1.1]])
    for w in (a, b):
        w.reset(theta, 0.045, seeds=[11])
    noise = a.encoder_noise(0, 1500)  # more than one block of draws
    lay = a.layout(0)
    q = lay["quantum"]
    for k in range(1500):
        enc = b.read_encoders()[0]
        expect = np.rint((b.qpos[0] + noise[k]) / q) * q
        np.testing.assert_array_equal(enc, expect)
        if k % 200 == 0:
            b.step(np.zeros((1, 2, 3)), np.zeros((1, 3)))
    assert lay["qadr"].shape == (2, 3) and lay["limit"].shape == (3,) and q > 0
