"""The operator's side of a session: the command words, the control socket (its server and
its light client), session plans and the live console (a process of its own, on the socket).

It may import :mod:`rigctl.session`, :mod:`rigctl.data`, :mod:`rigctl.view` and
:mod:`rigctl.control`; only :mod:`rigctl.cli` imports it. Its clients' modules
(:mod:`~rigctl.operator.words`, :mod:`~rigctl.operator.client`,
:mod:`~rigctl.operator.sessions`, :mod:`~rigctl.operator.console`) import none of those, so
that ``rigctl ctl`` and ``rigctl console`` start light. The session states themselves live
in :mod:`rigctl.control.states`, since the loop enforces them on its own thread.
"""
