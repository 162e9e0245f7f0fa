"""The rig configuration: its sections, how a file and ``--set`` overrides are read, and
the calibration files.

:mod:`rigctl.config.rig`
    The sections of a rig configuration composed into one model (``RigConfig``), each
    layer's own schema among them, and the section of a plug-in backend that
    ``rig.backend`` names; :func:`~rigctl.config.rig.load_rig_config`.
:mod:`rigctl.config.loading`
    TOML files and the packaged defaults, ``--set`` overrides, and validation errors as
    one line per problem naming its key (``ConfigError``).
:mod:`rigctl.config.calibration`
    Calibration files, one per sensor, applied to ``[channels]``.

It may import :mod:`rigctl.data` and :mod:`rigctl.control` (the settings the tick
validates with), :mod:`drivers` and :mod:`model`; the session and everything above it
import it.
"""
