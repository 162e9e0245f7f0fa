"""Hardware abstraction layer of rigctl: one rig interface, backends by name.

``drivers`` knows nothing of PID control or recording. Every backend speaks raw
signals (volts) through the same channel map, so calibration, estimation and
safety run the same code on hardware and in simulation.
"""
