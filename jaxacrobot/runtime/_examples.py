"""Example artifact documents for tests and benchmarks (numpy only).

The robot is plausible, not identified: a 27 mm bore / 10 mm rod cylinder with 0.1 m stroke,
6 bar supply, the paper's four-state LQR gain (Sec. VII-A), and for the dynamic controller a
random stable continuous-time system of the paper's H-infinity order (19 states, Sec. VII-B)
discretized exactly. Nothing here is a validated design; it exercises the runtime.

Geometry note: with A/B = D/E (e.g. A = D = 0.02, B = E = 0.1) one gets a = d, so s = q2 and
the moment arm J = C F sin(q2) / S vanishes at q2 = 0; the example uses A = 0.1, B = 0.02 so that
s = q2 + 1.176 rad keeps J well away from zero over q2 in [-1, 1].
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np

from .artifact import FORMAT, FORMAT_VERSION, discretize

#: Paper Sec. VII-A four-state LQR gain (N m/rad, N m s/rad), used as u = u_eq - K (x - x_eq).
PAPER_LQR_K = (11.93, 17.26, 6.58, 4.0716)

BORE = 0.027  # m
ROD = 0.010  # m


def example_cylinder() -> dict[str, float]:
    """Cylinder geometry (m); x(q2) spans about [0.011, 0.091] m for q2 in [-1, 1] rad."""
    return {"A": 0.1, "B": 0.02, "C": 0.05, "D": 0.02, "E": 0.1, "F": 0.25, "S0": 0.19,
            "stroke": 0.1}


def example_pneumatic() -> dict[str, float]:
    """Cylinder areas (m^2), dead volumes (m^3), pressures (Pa), gas and valve constants."""
    A1 = math.pi * BORE**2 / 4
    A0 = math.pi * ROD**2 / 4
    return {"A1": A1, "A2": A1 - A0, "A0": A0, "V10": 2e-5, "V20": 2e-5, "P0": 1.013e5,
            "Ps": 6e5, "k": 1.4, "R_gas": 287.0, "T": 293.0, "c1": 0.004}


def example_limits() -> dict[str, float]:
    """Safety limits for the example robot (SI units)."""
    return {
        "torque_max": 5.0,
        "valve_max": 1.0,
        "q1_min": 0.0,
        "q1_max": 2.0,
        "q2_min": -1.0,
        "q2_max": 1.0,
        "p_min": 5e4,
        "p_max": 8e5,
        "max_frame_age_s": 0.02,
        "max_step_s": 5e-4,
        "valve_safe": 0.0,
    }


def random_stable_controller(n: int, seed: int = 0):
    """A random stable continuous-time (n, 4 -> 1) controller (A, B, C, D).

    Eigenvalues of A lie in a disc of radius about 10 rad/s centred at -12 rad/s.
    """
    rng = np.random.default_rng(seed)
    A = 10.0 * rng.standard_normal((n, n)) / math.sqrt(n) / 1.5 - 12.0 * np.eye(n)
    assert np.max(np.linalg.eigvals(A).real) < 0
    B = rng.standard_normal((n, 4))
    C = 2.0 * rng.standard_normal((1, n)) / math.sqrt(n)
    D = -0.5 * np.array([PAPER_LQR_K]) * (1 + 0.1 * rng.standard_normal((1, 4)))
    return A, B, C, D


def example_document(
    controller: Literal["lqr", "hinf"] = "lqr",
    actuator: Literal["pneumatic", "torque"] = "pneumatic",
    *,
    n_states: int = 19,
    dt: float = 1e-3,
    method: Literal["zoh", "tustin"] = "zoh",
    seed: int = 0,
) -> dict[str, Any]:
    """An example artifact document (without ``sha256``; :func:`write_artifact` adds it).

    Args:
        controller: ``"lqr"`` (state feedback with :data:`PAPER_LQR_K`) or ``"hinf"`` (random
            stable dynamic controller of ``n_states`` states).
        actuator: ``"pneumatic"`` or ``"torque"``.
        n_states: order of the dynamic controller.
        dt: sample period (s).
        method: discretization of the dynamic controller.
        seed: random seed of the dynamic controller.

    Returns:
        A JSON-ready dict.
    """
    set_point = {"x_eq": [math.pi / 4, -0.3, 0.0, 0.0], "u_eq": 0.5}
    if controller == "lqr":
        ctrl: dict[str, Any] = {"kind": "state_feedback", "K": list(PAPER_LQR_K), **set_point, "dt": dt}
    else:
        A, B, C, D = random_stable_controller(n_states, seed)
        Ad, Bd, Cd, Dd = discretize(A, B, C, D, dt, method)
        ctrl = {
            "kind": "linear",
            "A": A.tolist(),
            "B": B.tolist(),
            "C": C.tolist(),
            "D": D.tolist(),
            **set_point,
            "discrete": {"method": method, "dt": dt, "Ad": Ad.tolist(), "Bd": Bd.tolist(),
                         "Cd": Cd.tolist(), "Dd": Dd.tolist()},
        }
    if actuator == "pneumatic":
        act: dict[str, Any] = {
            "mode": "pneumatic",
            "cylinder": example_cylinder(),
            "pneumatic": example_pneumatic(),
            "force_loop": {"kp": 60.0, "kv": 1.0},
        }
    else:
        act = {"mode": "torque"}
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "jaxacrobot_version": "0.1.0",
        "model": {"preset": "example", "r": 0.625, "m1": 1.0, "m2": 1.0},
        "controller": ctrl,
        "limits": example_limits(),
        "velocity_filter": {"cutoff_hz": 50.0},
        "actuator": act,
    }
