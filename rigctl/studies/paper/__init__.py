"""The paper study: the paper's section III on the simulated rig (Figs. 4, 7, 8).

For each load amplitude A_D (25, 35, 50, 75 N) of the paper's axial load
``F(t) = A_D sin(w t/10 + pi/2) sin(w t/5 + pi/2) - A_D`` two recorded sessions run
on the virtual clock through the same loop and simulated rig as ``rigctl run``
(:func:`rigctl.studies.sweep.run_sweep`, cases in parallel, resumable run folders under
``OUT/runs/<case>/``):

* the passive bearing (THB): ``control.mode = "passive"``, a constant valve voltage,
  i.e. a constant supply pressure;
* the active bearing (ATHB): the PID with the paper's gains 7.5 / 15 / 0.05.

Then small one-at-a-time sensitivity sweeps at A_D = 50 N over every assumption the
paper leaves open (gains, taper fraction, cavitation, set point, passive supply
pressure, the chamber's force). The figures are computed over the analysis window,
the last ``window_s`` of each run, from the simulated rig's true gap (``true_gap_m``:
no probe noise or runout) and the friction power loss sampled at 100 Hz.

Definitions (the paper does not define its "magnitude of oscillation"):

* ``pp``: peak-to-peak of the gap over the analysis window, max(h) - min(h). The
  headline uses it: it measures the motion alone, whatever the mean gap.
* ``maxdev``: the largest deviation from the set point, max |h - h_sp|, which also
  counts a mean gap off the set point (the paper's "as close to the set point as
  possible").

Outputs in OUT: ``pressure.png``, ``temperature.png`` (Fig. 4), ``fig7_trajectories.png``
and ``.csv``, ``fig8_comparison.png`` and ``.csv``, ``sensitivity.csv``,
``results.json`` and ``report.md``.

Modules: :mod:`.plan` (amplitudes, durations, the sensitivity variants),
:mod:`.physics` (the passive bearing's supply pressure, the figures of one run),
:mod:`.results` (reductions, the paper's claims and verdicts), :mod:`.figures`
(Figs. 4, 7, 8 and the CSVs), :mod:`.report` (``report.md``) and :mod:`.study`
(:func:`~rigctl.studies.paper.study.run_paper_study`, the sweep that ties them).
"""
