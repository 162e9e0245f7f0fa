"""The operator's side of a session: the command words, the control socket and its client,
session plans and the live console.

It may import :mod:`rigctl.session`, :mod:`rigctl.data`, :mod:`rigctl.view` and
:mod:`rigctl.control`; only :mod:`rigctl.cli` imports it. The session states themselves
live in :mod:`rigctl.control.states`, since the loop enforces them on its own thread.
"""
