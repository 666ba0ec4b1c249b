"""Numpy-only deployment runtime: load an exported controller and run the balance loop.

Imports nothing from the rest of jaxacrobot and never imports JAX; the robot's computer needs
only Python's standard library and numpy. See ``docs/runtime.md``.
"""

from ._types import REASON_CODES as REASON_CODES
from ._types import Command as Command
from ._types import Reason as Reason
from ._types import SensorFrame as SensorFrame
from ._types import Telemetry as Telemetry
from .artifact import FORMAT as FORMAT
from .artifact import FORMAT_VERSION as FORMAT_VERSION
from .artifact import Artifact as Artifact
from .artifact import ArtifactError as ArtifactError
from .artifact import checksum as checksum
from .artifact import from_document as from_document
from .artifact import load_artifact as load_artifact
from .artifact import loads_artifact as loads_artifact
from .artifact import write_artifact as write_artifact
from .balance import BalanceRuntime as BalanceRuntime
from .hardware import Hardware as Hardware
from .loop import LOG_COLUMNS as LOG_COLUMNS
from .loop import LoopConfig as LoopConfig
from .loop import LoopStats as LoopStats
from .loop import run_loop as run_loop
from .udp import FrameError as FrameError
from .udp import UdpConfig as UdpConfig
from .udp import UdpHardware as UdpHardware
from .udp import decode_command as decode_command
from .udp import decode_sensor as decode_sensor
from .udp import encode_command as encode_command
from .udp import encode_sensor as encode_sensor
