"""The paper study: the paper's section III on the simulated rig (Figs. 4, 7, 8).

Two configurations side by side, each case a recorded session on the virtual clock
through the same loop and simulated rig as ``rigctl run``
(:func:`rigctl.studies.sweep.run_sweep`, cases in parallel, resumable run folders under
``OUT/runs/<case>/``):

* the **paper profile** (default ``config/paper-sim.toml``): the paper's simulation as
  the paper ran it, a 20 kHz loop acting as the continuous PID of its equations, no
  derivative filter, noise-free probes, and the values the paper leaves open identified
  from its own claims (``rigctl study identify``);
* the **realizable rig** (default ``config/sim.toml``): the rig's own loop and probes.

For each load amplitude A_D (25, 35, 50, 75 N) of the paper's axial load
``F(t) = A_D sin(w t/10 + pi/2) sin(w t/5 + pi/2) - A_D``: the passive bearing (THB,
``control.mode = "passive"``, the configuration's constant valve voltage, i.e. its
passive supply pressure), the active bearing (ATHB, the PID), and a THB sized for the
mean load. Then one-at-a-time sensitivity sweeps of the paper profile at A_D = 50 N
over every assumption the paper leaves open. The figures are computed over the analysis
window, the last ``window_s`` of each run, from the simulated rig's true gap
(``true_gap_m``) and the friction power loss sampled at 100 Hz.

Definitions (the paper does not define its "magnitude of oscillation"):

* ``pp``: peak-to-peak of the gap over the analysis window, max(h) - min(h). The
  headline uses it: it measures the motion alone, whatever the mean gap.
* ``maxdev``: the largest deviation from the set point, max |h - h_sp|, which also
  counts a mean gap off the set point (the paper's "as close to the set point as
  possible").

Outputs in OUT: ``pressure.png``, ``temperature.png`` (Fig. 4),
``fig7_trajectories[_rig].png`` and ``.csv``, ``fig8_comparison[_rig].png``,
``fig8_comparison.csv``, ``sensitivity.csv``, ``results.json`` and ``report.md``.

Modules: :mod:`.plan` (amplitudes, durations, the sensitivity variants),
:mod:`.physics` (the passive bearing's supply pressure, the figures of one run),
:mod:`.results` (reductions, the paper's claims and verdicts, the identification's
objective on the runs), :mod:`.figures` (Figs. 4, 7, 8 and the CSVs), :mod:`.report`
(``report.md``) and :mod:`.study` (:func:`~rigctl.studies.paper.study.run_paper_study`,
the sweep that ties them).
"""
