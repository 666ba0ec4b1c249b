"""Region-of-attraction maps: grids, criteria, the sharded sweep, certificates, figures."""

from jaxacrobot.roa.certificate import Certificate as Certificate
from jaxacrobot.roa.certificate import certify as certify
from jaxacrobot.roa.experiment import build_controller as build_controller
from jaxacrobot.roa.experiment import run_roa as run_roa
from jaxacrobot.roa.figures import plot_map as plot_map
from jaxacrobot.roa.grid import Grid as Grid
from jaxacrobot.roa.grid import GridSpec as GridSpec
from jaxacrobot.roa.grid import make_grid as make_grid
from jaxacrobot.roa.grid import offsets_deg as offsets_deg
from jaxacrobot.roa.sweep import Criteria as Criteria
from jaxacrobot.roa.sweep import SweepResult as SweepResult
from jaxacrobot.roa.sweep import compile_ahead as compile_ahead
from jaxacrobot.roa.sweep import sweep as sweep
