"""The two-rate real-time runtime (DESIGN.md §10): 1 kHz control, 50 Hz policy, motors off on every exit.

The 1 kHz step (:mod:`~bilateral_il.runtime.steps`) runs in OpenHaptics' servo loop for
Touch devices or in a thread paced by the wall clock for the simulator
(:mod:`~bilateral_il.runtime.clocks`); the policy runs in its own thread
(:mod:`~bilateral_il.runtime.handoff`); :mod:`~bilateral_il.runtime.session` owns the
safety sequence, :mod:`~bilateral_il.runtime.timing` the timing record, and
:mod:`~bilateral_il.runtime.api` puts them together for the commands.
"""
