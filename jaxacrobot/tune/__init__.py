"""Gradient-based design tuning: a differentiable basin surrogate, optax loops, parametrizations.

``main(config_path, out_dir)`` runs one tuning experiment (``jaxacrobot tune CONFIG --out DIR``);
see docs/tune.md.
"""

from jaxacrobot.tune.config import TuneConfig as TuneConfig
from jaxacrobot.tune.config import load_tune_config as load_tune_config
from jaxacrobot.tune.config import parse_tune_config as parse_tune_config
from jaxacrobot.tune.config import tune_to_toml as tune_to_toml
from jaxacrobot.tune.experiment import build_problem as build_problem
from jaxacrobot.tune.experiment import main as main
from jaxacrobot.tune.experiment import run_tune as run_tune
from jaxacrobot.tune.objective import Constraint as Constraint
from jaxacrobot.tune.objective import Evaluation as Evaluation
from jaxacrobot.tune.objective import Goal as Goal
from jaxacrobot.tune.objective import Problem as Problem
from jaxacrobot.tune.objective import evaluate as evaluate
from jaxacrobot.tune.optimize import OptimizeResult as OptimizeResult
from jaxacrobot.tune.optimize import OptimizerSpec as OptimizerSpec
from jaxacrobot.tune.optimize import optimize as optimize
from jaxacrobot.tune.optimize import value_and_grad_fn as value_and_grad_fn
from jaxacrobot.tune.parametrize import Design as Design
from jaxacrobot.tune.parametrize import HinfCutoffs as HinfCutoffs
from jaxacrobot.tune.parametrize import LQRParametrization as LQRParametrization
from jaxacrobot.tune.parametrize import RadiusBounds as RadiusBounds
from jaxacrobot.tune.plant import PlantParams as PlantParams
from jaxacrobot.tune.plant import lag_saturated_dynamics as lag_saturated_dynamics
from jaxacrobot.tune.plant import saturated_dynamics as saturated_dynamics
from jaxacrobot.tune.plant import smooth_saturated_dynamics as smooth_saturated_dynamics
from jaxacrobot.tune.plant import soft_saturate as soft_saturate
from jaxacrobot.tune.search import random_search as random_search
from jaxacrobot.tune.surrogate import Margins as Margins
from jaxacrobot.tune.surrogate import SurrogateSpec as SurrogateSpec
from jaxacrobot.tune.surrogate import margins as margins
from jaxacrobot.tune.verify import exact_count as exact_count
