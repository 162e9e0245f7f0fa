"""The plant identified on the rig, and the closed loop measured on it (commissioning).

* :mod:`~rigctl.studies.plant.response`: the measured frequency response of a recording
  excited by a multisine (:mod:`rigctl.control.excitation`), per excited line, with its
  variance over the realizations;
* :mod:`~rigctl.studies.plant.fit`: the valve (gain, time constant, dead time) and the
  rotor on its film (stiffness, damping, force per pascal, per unit mass) fitted to it,
  with standard errors;
* :mod:`~rigctl.studies.plant.identify`: ``rigctl identify``, an excitation session and
  the fit, written as ``plant.toml`` (:mod:`rigctl.config.plant_file`) with a figure;
* :mod:`~rigctl.studies.plant.sensitivity`: the closed loop's sensitivity measured on the
  rig with an excitation added to the command, judged as ISO 14839-3 judges magnetic
  bearings.

docs/commissioning.md is the procedure.
"""
