"""The gap loop, linearised at an operating point: ``rigctl analyse``.

:mod:`~rigctl.studies.loop.analysis` (the loop's margins, poles and responses),
:mod:`~rigctl.studies.loop.observer_analysis` (the observer law's figures, on its loop
:mod:`rigctl.control.observer_loop` and the sampled models :mod:`rigctl.control.sampled`),
:mod:`~rigctl.studies.loop.state_feedback_bound` (the full-state-feedback bound) and
:mod:`~rigctl.studies.loop.passive_reference` (the passive bearing as the rig runs it).
"""
