"""The quality index of a run (:mod:`~rigctl.studies.quality.index`: friction power loss and the
stability of the rotor's motion in one number) and ``rigctl study quality``
(:mod:`~rigctl.studies.quality.study`: the index over set point gap x roughness x A_D).
"""
