"""The two-rate real-time runtime (DESIGN.md §10): 1 kHz control, 50 Hz policy, motors off on every exit.

The 1 kHz tick is C (sim/servo_law.h, the control law the batch loops use too): in
OpenHaptics' servo loop for Touch devices (:mod:`~bilateral_il.runtime.hdservo`, the HD
servo shim sim/servo_hd.c) and on a C thread paced by absolute deadlines for the simulator
(:mod:`~bilateral_il.runtime.servo`); the policy runs beside it in a Python thread, through
a lock-free handoff with a fixed latency δ. :mod:`~bilateral_il.runtime.api` puts them
together for the commands. The former Python tick (:mod:`~bilateral_il.runtime.steps` in
:mod:`~bilateral_il.runtime.clocks`' loops, :mod:`~bilateral_il.runtime.session`'s safety
sequence, :mod:`~bilateral_il.runtime.handoff`'s worker) remains for ``tick="python"`` and
where no C compiler is found; :mod:`~bilateral_il.runtime.timing` holds the timing record.
"""
