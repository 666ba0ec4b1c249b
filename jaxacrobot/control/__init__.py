"""Control design: controllers, linearization, Riccati equations, LQR, H-infinity synthesis,
reduction, robust stability (:mod:`jaxacrobot.control.robust`), and the designs a config names."""

from jaxacrobot.control.controllers import Controller as Controller
from jaxacrobot.control.controllers import LinearController as LinearController
from jaxacrobot.control.controllers import Measured as Measured
from jaxacrobot.control.controllers import StateFeedback as StateFeedback
from jaxacrobot.control.controllers import closed_loop as closed_loop
from jaxacrobot.control.controllers import from_dict as from_dict
from jaxacrobot.control.controllers import to_dict as to_dict
from jaxacrobot.control.designs import LQR as LQR
from jaxacrobot.control.designs import Gains as Gains
from jaxacrobot.control.designs import GainSchedule as GainSchedule
from jaxacrobot.control.designs import Hinf as Hinf
from jaxacrobot.control.designs import HinfSynthesis as HinfSynthesis
from jaxacrobot.control.designs import ObserverInit as ObserverInit
from jaxacrobot.control.designs import OutputFeedback as OutputFeedback
from jaxacrobot.control.designs import ScheduledGains as ScheduledGains
from jaxacrobot.control.designs import RobotLQR as RobotLQR
from jaxacrobot.control.designs import design_hinf as design_hinf
from jaxacrobot.control.designs import gain_schedule as gain_schedule
from jaxacrobot.control.designs import hinf_controller as hinf_controller
from jaxacrobot.control.designs import observer_design as observer_design
from jaxacrobot.control.designs import paper_lqr as paper_lqr
from jaxacrobot.control.designs import reduce_design as reduce_design
from jaxacrobot.control.designs import robot_lqr as robot_lqr
from jaxacrobot.control.designs import scheduled_gain as scheduled_gain
from jaxacrobot.control.hinf import HinfResult as HinfResult
from jaxacrobot.control.hinf import hinfsyn as hinfsyn
from jaxacrobot.control.linearize import linearize as linearize
from jaxacrobot.control.lqr import LQRResult as LQRResult
from jaxacrobot.control.lqr import lqr as lqr
from jaxacrobot.control.reduce import reduce as reduce
from jaxacrobot.control.riccati import AREResult as AREResult
from jaxacrobot.control.riccati import care as care
from jaxacrobot.control.riccati import solve_are as solve_are
from jaxacrobot.control.riccati import solve_lyapunov as solve_lyapunov
from jaxacrobot.control.weights import Weights as Weights
