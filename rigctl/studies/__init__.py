"""Research on the simulated rig: parameter sweeps, the paper study, the quality index
and its study, PID tuning, the linearised loop's analysis and the film-map plots.

It may import :mod:`rigctl.session.run`, :mod:`rigctl.data`, :mod:`rigctl.control`, the
configuration modules, :mod:`drivers` and :mod:`model`; never :mod:`rigctl.cli`.
"""
