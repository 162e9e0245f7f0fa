"""Research on the simulated rig, by group: ``sweep`` (sessions through an executor),
``paper/`` (the paper's study and its claims), ``identify/`` (the paper's open parameters
from its claims), ``quality/`` (the quality index and its study), ``loop/`` (the
linearised loop's analysis), ``tune`` (PID tuning), ``plots`` (the film maps) and
``simulated`` (the simulated rig as the studies use it).

It may import :mod:`rigctl.session`, :mod:`rigctl.data`, :mod:`rigctl.control`,
:mod:`rigctl.config`, :mod:`drivers` and :mod:`model`; never :mod:`rigctl.cli`.
"""
