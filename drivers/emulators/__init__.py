"""Emulated rig devices for bring-up and tests: the serial line protocol on a pseudo-terminal,
the CAN frame layout on a python-can bus or as an slcan adapter on a pseudo-terminal, each
answering from fixed voltages (tests) or from the simulated rig running on the wall clock
(``rigctl emulate``), so a host session drives the film model through the real backend.
"""
