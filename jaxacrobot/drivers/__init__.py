"""Experiment drivers: each takes a spec (a config loaded by :mod:`jaxacrobot.spec`) and
returns results; :mod:`.output` writes them all at once, :mod:`.figures` draws them.

* :mod:`.roa`: ``jaxacrobot roa`` / ``response`` (:class:`RoaSpec`, :func:`run_roa`);
* :mod:`.synth`: ``jaxacrobot synth`` (:class:`SynthSpec`, :func:`run_synth`);
* :mod:`.tune`: ``jaxacrobot tune`` (:class:`TuneSpec`, :func:`run_tune`);
* :mod:`.export`: ``jaxacrobot export`` (JAX designs -> runtime artifacts);
* :mod:`.emulate`: ``jaxacrobot emulate`` (:class:`EmulatorSpec`, :func:`run_emulate`);
* :mod:`.info`: ``jaxacrobot info``.
"""

from jaxacrobot.drivers.emulate import EmulatorSpec as EmulatorSpec
from jaxacrobot.drivers.emulate import run_emulate as run_emulate
from jaxacrobot.drivers.export import export_artifact as export_artifact
from jaxacrobot.drivers.export import export_from_result as export_from_result
from jaxacrobot.drivers.export import export_from_spec as export_from_spec
from jaxacrobot.drivers.roa import RoaSpec as RoaSpec
from jaxacrobot.drivers.roa import run_roa as run_roa
from jaxacrobot.drivers.synth import SynthSpec as SynthSpec
from jaxacrobot.drivers.synth import run_synth as run_synth
from jaxacrobot.drivers.tune import TuneSpec as TuneSpec
from jaxacrobot.drivers.tune import run_tune as run_tune
