"""The rerun live view: viewer sinks, the blueprint, frame and event encoding, and the
film-map worker process that draws pressure and temperature fields off the loop.

It may import :mod:`rigctl.control` (the frame schema) and :mod:`model` (the film
fields it draws); nothing of sessions, recording or studies.
"""
