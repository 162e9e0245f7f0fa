"""How a run ended, as ``summary.json`` records it and ``rigctl run`` exits.

Five endings, each with its own exit status of ``rigctl run`` (docs/safety.md):

=====================  ======  ==============================================================
``ended``              status  meaning
=====================  ======  ==============================================================
``completed``          0       ran for its duration (or to the end of a replayed recording)
``error``              1       an exception ended it (the rig failed, a bug); ``error`` says which
``tripped``            3       the safety monitor tripped; the rig was held in its safe state
``recording failed``   4       the recording could not be written (full disk, read-only
                               folder, writer stopped): the rig was stopped at once
``interrupted``        130     Ctrl-C or SIGTERM
=====================  ======  ==============================================================

Status 2 is a bad configuration or argument (nothing ran); 5 is a damaged recording
given to ``export`` or ``replay`` (docs/safety.md).

When several apply, the first in this order wins: recording failed, error, interrupted,
tripped, completed. A recording that failed is the least trustworthy run; an interrupt
keeps the status a shell expects of one (130), and the summary still holds the trip
(``safety``, ``trip_cause``), which ``rigctl run`` prints with the interrupt.
"""
from __future__ import annotations

COMPLETED = "completed"
ERROR = "error"
TRIPPED = "tripped"
RECORDING_FAILED = "recording failed"
INTERRUPTED = "interrupted"

ENDINGS = (COMPLETED, ERROR, TRIPPED, RECORDING_FAILED, INTERRUPTED)

#: Exit status of ``rigctl run`` for each ending.
EXIT_STATUS = {COMPLETED: 0, ERROR: 1, TRIPPED: 3, RECORDING_FAILED: 4, INTERRUPTED: 130}
#: A bad configuration or command-line argument: nothing ran.
BAD_INPUT_STATUS = 2
#: ``export`` or ``replay`` given a corrupt recording, or one with no good frame.
DAMAGED_STATUS = 5


def ending(*, recording_failed: bool = False, error: bool = False, tripped: bool = False,
           interrupted: bool = False) -> str:
    """The ending of a run from what happened to it (see the module docstring for the order)."""
    if recording_failed:
        return RECORDING_FAILED
    if error:
        return ERROR
    if interrupted:
        return INTERRUPTED
    if tripped:
        return TRIPPED
    return COMPLETED


def exit_text(ended: str, error_text: str | None = None) -> str:
    """The summary's older ``exit`` field, kept for its readers (a study resumes the cases
    whose ``exit`` is ``ok``): ``ok`` for a run that went to its end, tripped or not,
    ``error: <type>: <message>`` for an error, else the ending itself. ``ended`` is the
    field that says how a run ended."""
    if ended in (COMPLETED, TRIPPED):
        return "ok"
    if ended == ERROR and error_text:
        return f"error: {error_text}"
    return ended
