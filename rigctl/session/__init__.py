"""One recorded session: the rig and the loop built from a configuration, the law designed
for it, the run, and how it ends.

:mod:`rigctl.session.run`
    ``build_rig``, ``build_loop`` and ``run_session``: a rig, a loop, a recorder and the
    sinks composed into one recorded session.
:mod:`rigctl.session.law`
    The observer law of a configuration, designed at its set point.
:mod:`rigctl.session.end`
    How a session ends: the watch over its writer, the summary's safety figures.
:mod:`rigctl.session.sim_batch`
    The simulated rig's compiled batch of ticks (the virtual clock's fast path).
:mod:`rigctl.session.fanout`
    One callable for several sinks (the loop's frames and events to the recorder and the
    live view).

It may import :mod:`rigctl.config`, :mod:`rigctl.data`, :mod:`rigctl.view`,
:mod:`rigctl.control`, :mod:`drivers` and :mod:`model`; the replays, the studies, the
operator's side and the command line import it.
"""
