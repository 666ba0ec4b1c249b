"""Array type names used in docstrings and annotations.

Shapes are documented where the names are used, e.g. ``x: State`` is ``(4,)``
``[q1, q2, q1dot, q2dot]`` in rad and rad/s.
"""

from typing import Any

import jax

Array = jax.Array
ArrayLike = jax.typing.ArrayLike
Scalar = Any  # a float or a 0-d array (possibly a tracer)
State = jax.Array  # (4,) [q1, q2, q1dot, q2dot] (rad, rad/s)
Config = jax.Array  # (2,) [q1, q2] (rad)
Velocity = jax.Array  # (2,) [q1dot, q2dot] (rad/s)
