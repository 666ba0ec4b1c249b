"""Control design: linearization, Riccati equations, LQR, H-infinity synthesis, reduction, controllers."""

from jaxacrobot.control.linearize import linearize as linearize
from jaxacrobot.control.lqr import LQRResult as LQRResult
from jaxacrobot.control.lqr import lqr as lqr
from jaxacrobot.control.riccati import AREResult as AREResult
from jaxacrobot.control.riccati import care as care
from jaxacrobot.control.riccati import solve_are as solve_are
from jaxacrobot.control.riccati import solve_lyapunov as solve_lyapunov
from jaxacrobot.control.controllers import LinearController as LinearController
from jaxacrobot.control.controllers import Measured as Measured
from jaxacrobot.control.controllers import StateFeedback as StateFeedback
from jaxacrobot.control.hinf import HinfResult as HinfResult
from jaxacrobot.control.hinf import hinfsyn as hinfsyn
from jaxacrobot.control.reduce import reduce as reduce
from jaxacrobot.control.weights import Weights as Weights
