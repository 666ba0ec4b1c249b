"""Control design: linearization, Riccati equations, LQR."""

from jaxacrobot.control.linearize import linearize as linearize
from jaxacrobot.control.lqr import LQRResult as LQRResult
from jaxacrobot.control.lqr import lqr as lqr
from jaxacrobot.control.riccati import AREResult as AREResult
from jaxacrobot.control.riccati import care as care
from jaxacrobot.control.riccati import solve_are as solve_are
from jaxacrobot.control.riccati import solve_lyapunov as solve_lyapunov
