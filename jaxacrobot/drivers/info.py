"""``jaxacrobot info``: a model's parameters, linearization and LQR, as a report."""

from __future__ import annotations

import math

import jax.numpy as jnp
import numpy as np

from jaxacrobot.control.designs import PAPER_Q5, PAPER_R5, robot_lqr
from jaxacrobot.control.linearize import linearize
from jaxacrobot.control.lqr import lqr
from jaxacrobot.model.equilibria import equilibrium, upright
from jaxacrobot.model.params import AcrobotParams
from jaxacrobot.model.plant import TorquePlant
from jaxacrobot.model.presets import ROBOT_KP_5STATE, robot
from jaxacrobot.spec import dump

__all__ = ["info_report", "robot_report", "format_info", "format_robot"]


def info_report(p: AcrobotParams) -> dict:
    """Parameters, upright linearization, open-loop poles and the Q = I, R = 1 LQR."""
    x_eq, u_eq = upright(p)
    A, B = linearize(TorquePlant(p), x_eq, u_eq)
    res = lqr(A, B, jnp.eye(4), jnp.eye(1))
    poles = np.asarray(jnp.linalg.eigvals(A))

    def cplx(z):
        return [[float(v.real), float(v.imag)] for v in np.sort_complex(z)]

    return {
        "params": p.to_dict(),
        "units": p.units(),
        "x_eq": np.asarray(x_eq).tolist(),
        "u_eq": float(u_eq),
        "A": np.asarray(A).tolist(),
        "B": np.asarray(B).tolist(),
        "open_loop_poles": cplx(poles),
        "lqr": {"Q": "identity(4)", "R": 1.0, "K": np.asarray(res.K).tolist(),
                "closed_loop_poles": cplx(np.asarray(res.poles))},
    }


def format_info(name: str, rep: dict) -> str:
    """The text form of :func:`info_report`."""

    def mat(rows):
        return "\n".join("    [" + "  ".join(f"{v: 12.6f}" for v in row) + "]" for row in rows)

    def poles(ps):
        return ", ".join(f"{re:.4f}{im:+.4f}j" for re, im in ps)

    lines = [f"model: {name}", "parameters (SI):"]
    for key, value in rep["params"].items():
        lines.append(f"  {key:7s}= {value:<10g} {rep['units'][key]}")
    lines += [
        f"upright equilibrium: x_eq = {np.round(rep['x_eq'], 6).tolist()}, u_eq = {rep['u_eq']:g} N m",
        "linearization, state [q1, q2, q1dot, q2dot]:",
        "  A =", mat(rep["A"]),
        "  B =", mat(rep["B"]),
        f"open-loop poles: {poles(rep['open_loop_poles'])}",
        "LQR, Q = I, R = 1 (u = u_eq - K (x - x_eq)):",
        "  K = [" + "  ".join(f"{v:.4f}" for v in rep["lqr"]["K"][0]) + "]",
        f"closed-loop poles: {poles(rep['lqr']['closed_loop_poles'])}",
    ]
    return "\n".join(lines)


def robot_report(set_points_deg=(30.0, 45.0, 60.0)) -> dict:
    """Equilibria and LQR gains of the hardware robot at the paper's set points."""
    p = robot()
    # the paper turned the force loop down for its 5-state design (Sec. VII-A)
    p_slow = robot(kp=ROBOT_KP_5STATE)
    rows = []
    for q1 in set_points_deg:
        x_eq, tau_eq = equilibrium(p, math.radians(q1))
        lag = robot_lqr(p_slow, math.radians(q1), "lag")
        ideal = robot_lqr(p, math.radians(q1), "ideal")
        rows.append({
            "q1_deg": q1,
            "q2_deg": math.degrees(float(x_eq[1])),
            "tau_eq_Nm": float(tau_eq),
            "K_5state": np.asarray(lag.K).tolist(),
            "K_4state": np.asarray(ideal.K).tolist(),
            "poles_5state_max_real": float(np.max(np.real(np.asarray(lag.poles)))),
            "poles_4state_max_real": float(np.max(np.real(np.asarray(ideal.poles)))),
        })
    return {
        "model": "robot",
        "params": p.to_dict(),
        "actuator": dump(p.actuator),
        "lqr_5state": {"Q": list(PAPER_Q5), "R": PAPER_R5, "input": "u = J F_d (N m)", "kp_per_s": ROBOT_KP_5STATE},
        "lqr_4state": {"input": "joint torque (N m)"},
        "set_points": rows,
    }


def format_robot(rep: dict) -> str:
    """The text form of :func:`robot_report`."""
    lines = ["model: robot (pneumatic wheeled Acrobot)", "parameters (SI):"]
    lines += [f"  {k:7s}= {v:<12.6g}" for k, v in rep["params"].items()]
    for part, fields in rep["actuator"].items():
        lines.append(f"actuator.{part}: " + ", ".join(f"{k}={v:.4g}" for k, v in fields.items()))
    lines.append(f"set points (5-state LQR: Q = diag(15, 15, 1, 1, 1), R = 0.1, "
                 f"kp = {rep['lqr_5state']['kp_per_s']:.3f} 1/s; 4-state: ideal torque):")
    for row in rep["set_points"]:
        k5 = "  ".join(f"{v:.2f}" for v in row["K_5state"])
        k4 = "  ".join(f"{v:.3f}" for v in row["K_4state"])
        lines.append(f"  q1 = {row['q1_deg']:4.0f} deg: q2 = {row['q2_deg']:8.3f} deg, "
                     f"tau_eq = {row['tau_eq_Nm']:8.4f} N m")
        lines.append(f"      K5 = [{k5}]")
        lines.append(f"      K4 = [{k4}]")
    return "\n".join(lines)
