"""The gap loop, linearised at an operating point: ``rigctl analyse``.

:mod:`~rigctl.studies.loop.analysis` (the loop's margins, poles and responses),
:mod:`~rigctl.studies.loop.sampled` (sampled linear models), :mod:`~rigctl.studies.loop.observer_loop`
and :mod:`~rigctl.studies.loop.observer_analysis` (the observer law's loop and its figures),
:mod:`~rigctl.studies.loop.state_feedback_bound` (the full-state-feedback bound) and
:mod:`~rigctl.studies.loop.passive_reference` (the passive bearing as the rig runs it).
"""
