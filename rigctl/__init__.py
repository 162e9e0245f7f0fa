"""rigctl: the application that runs the active thrust hybrid bearing test rig.

It composes the film model (:mod:`model`) and the hardware abstraction layer
(:mod:`drivers`) into the control loop, recording, live view, replay, studies and
the command line. Imports run ``rigctl -> drivers -> model``, never back up.
"""

__version__ = "0.1.0"
