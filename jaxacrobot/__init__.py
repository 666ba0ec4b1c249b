"""jaxacrobot: balance control of the (wheeled, pneumatic) Acrobot in JAX.

The top-level package stays import-light (it never imports JAX) so that the
numpy-only deployment runtime, :mod:`jaxacrobot.runtime`, can be imported on the
robot's computer. Subpackages are loaded on first attribute access::

    import jaxacrobot
    p = jaxacrobot.model.spong()
"""

import importlib as _importlib

__version__ = "0.2.0"

_SUBMODULES = ("model", "sim", "control", "roa", "tune", "drivers", "emulator", "runtime", "spec", "cli", "xla")


def __getattr__(name):
    if name in _SUBMODULES:
        return _importlib.import_module(f"{__name__}.{name}")
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__():
    return sorted(list(globals()) + list(_SUBMODULES))
