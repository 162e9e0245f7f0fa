"""``rigctl study identify``: the paper's open parameters estimated from its own claims.

:mod:`~rigctl.studies.identify.space` (the unknowns, their grids), :mod:`~rigctl.studies.identify.study`
(the runs), :mod:`~rigctl.studies.identify.fit` (the response surface and the fit of the
claims, :mod:`rigctl.studies.paper.claims`), :mod:`~rigctl.studies.identify.report` and
:mod:`~rigctl.studies.identify.plots` (the report, maps and profiles).
"""
