"""Experiment drivers: each takes a spec (a config loaded by :mod:`jaxacrobot.spec`) and
returns results; :mod:`.output` writes them all at once, :mod:`.figures` draws them.

* :mod:`.roa`: ``jaxacrobot roa`` / ``response`` (:class:`RoaSpec`, :func:`run_roa`);
* :mod:`.synth`: ``jaxacrobot synth`` (:class:`SynthSpec`, :func:`run_synth`);
* :mod:`.tune`: ``jaxacrobot tune`` (:class:`TuneSpec`, :func:`run_tune`);
* :mod:`.volume`: ``jaxacrobot volume`` (:class:`VolumeSpec`, :func:`run_volume`);
* :mod:`.export`: ``jaxacrobot export`` (JAX designs -> runtime artifacts);
* :mod:`.emulate`: ``jaxacrobot emulate`` (:class:`EmulatorSpec`, :func:`run_emulate`);
* :mod:`.info`: ``jaxacrobot info``.

Names are loaded on first access (``from jaxacrobot.drivers import run_roa`` imports only the
``roa`` driver), so a command imports the drivers it runs and nothing else (the export driver
alone pulls in python-control and scipy.signal).
"""

#: name -> the driver module that defines it
_NAMES = {
    "EmulatorSpec": "emulate",
    "run_emulate": "emulate",
    "export_artifact": "export",
    "export_from_result": "export",
    "export_from_spec": "export",
    "RoaSpec": "roa",
    "run_roa": "roa",
    "SynthSpec": "synth",
    "run_synth": "synth",
    "TuneSpec": "tune",
    "run_tune": "tune",
    "VolumeSpec": "volume",
    "run_volume": "volume",
}

__all__ = sorted(_NAMES)


def __getattr__(name):
    module = _NAMES.get(name)
    if module == "emulate":
        from jaxacrobot.drivers import emulate as m
    elif module == "export":
        from jaxacrobot.drivers import export as m
    elif module == "roa":
        from jaxacrobot.drivers import roa as m
    elif module == "synth":
        from jaxacrobot.drivers import synth as m
    elif module == "tune":
        from jaxacrobot.drivers import tune as m
    elif module == "volume":
        from jaxacrobot.drivers import volume as m
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    return getattr(m, name)


def __dir__():
    return sorted(list(globals()) + list(_NAMES))
