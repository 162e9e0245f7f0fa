"""The rig backends, each registered by name in :mod:`drivers.registry`: ``sim`` (the
simulated rig on the film model), ``nidaqmx``, ``serial``, ``can`` and ``replay``.

A backend may import :mod:`drivers` (the rig interface, channel map, errors, loads,
film cache) and :mod:`model`; never :mod:`rigctl`. Each is imported only when its name
is asked for, so a missing hardware library costs nothing until then.
"""
