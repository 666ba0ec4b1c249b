"""Region-of-attraction maps: grids, criteria, the sharded sweep (of one design or a population),
certificates and proven basins, rest points, responses, basin volumes."""

from jaxacrobot.roa.basin import BasinProof as BasinProof
from jaxacrobot.roa.basin import prove_basin as prove_basin
from jaxacrobot.roa.certificate import Certificate as Certificate
from jaxacrobot.roa.certificate import certify as certify
from jaxacrobot.roa.fragile import Fragility as Fragility
from jaxacrobot.roa.fragile import count_range as count_range
from jaxacrobot.roa.fragile import fragile_cells as fragile_cells
from jaxacrobot.roa.grid import Grid as Grid
from jaxacrobot.roa.grid import GridSpec as GridSpec
from jaxacrobot.roa.grid import make_grid as make_grid
from jaxacrobot.roa.grid import offsets_deg as offsets_deg
from jaxacrobot.roa.population import PopulationResult as PopulationResult
from jaxacrobot.roa.population import sweep_designs as sweep_designs
from jaxacrobot.roa.response import Response as Response
from jaxacrobot.roa.response import push_response as push_response
from jaxacrobot.roa.rest import rest_point as rest_point
from jaxacrobot.roa.sweep import DEFAULT_DT as DEFAULT_DT
from jaxacrobot.roa.sweep import Criteria as Criteria
from jaxacrobot.roa.sweep import SimOptions as SimOptions
from jaxacrobot.roa.sweep import SweepResult as SweepResult
from jaxacrobot.roa.sweep import compile_ahead as compile_ahead
from jaxacrobot.roa.sweep import sweep as sweep
from jaxacrobot.roa.volume import VolumeBox as VolumeBox
from jaxacrobot.roa.volume import VolumeResult as VolumeResult
from jaxacrobot.roa.volume import velocity_slices as velocity_slices
from jaxacrobot.roa.volume import volume as volume
