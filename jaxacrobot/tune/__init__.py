"""Gradient-based design tuning: design variables by name, a differentiable basin surrogate,
optax loops, random search and exact verification (docs/tune.md).

The experiment driver (``jaxacrobot tune CONFIG --out DIR``) is :mod:`jaxacrobot.drivers.tune`.
"""

from jaxacrobot.tune.certified import CertifiedScores as CertifiedScores
from jaxacrobot.tune.certified import certified_scores as certified_scores
from jaxacrobot.tune.objective import Constraint as Constraint
from jaxacrobot.tune.objective import Evaluation as Evaluation
from jaxacrobot.tune.objective import Goal as Goal
from jaxacrobot.tune.objective import HinfSynthesisOptions as HinfSynthesisOptions
from jaxacrobot.tune.objective import Problem as Problem
from jaxacrobot.tune.objective import Realized as Realized
from jaxacrobot.tune.objective import evaluate as evaluate
from jaxacrobot.tune.objective import realize as realize
from jaxacrobot.tune.objective import validity as validity
from jaxacrobot.tune.optimize import OptimizeResult as OptimizeResult
from jaxacrobot.tune.optimize import OptimizerSpec as OptimizerSpec
from jaxacrobot.tune.optimize import evaluate_fn as evaluate_fn
from jaxacrobot.tune.optimize import optimize as optimize
from jaxacrobot.tune.optimize import value_and_grad_fn as value_and_grad_fn
from jaxacrobot.tune.search import random_search as random_search
from jaxacrobot.tune.surrogate import Margins as Margins
from jaxacrobot.tune.surrogate import SurrogateSpec as SurrogateSpec
from jaxacrobot.tune.surrogate import margins as margins
from jaxacrobot.tune.validation import Validation as Validation
from jaxacrobot.tune.variables import Candidate as Candidate
from jaxacrobot.tune.variables import Parametrization as Parametrization
from jaxacrobot.tune.variables import Variable as Variable
from jaxacrobot.tune.verify import ExactCounts as ExactCounts
from jaxacrobot.tune.verify import exact_count as exact_count
from jaxacrobot.tune.verify import exact_counts as exact_counts
from jaxacrobot.tune.verify import full_grid as full_grid
