"""Presets: Spong's Acrobot, the wheeled Acrobot of any radius, and the paper's robot.

:data:`PRESETS` is what configs name with ``[model] preset = "..."``; the other keys of the
table override the preset's fields.
"""

from __future__ import annotations

import math

from jaxacrobot.model.params import AcrobotParams
from jaxacrobot.model.pneumatic import ForceLoop, Linkage, PneumaticActuator

__all__ = ["spong", "wheeled", "robot", "robot_actuator", "PRESETS", "ROBOT_KP_FAST", "ROBOT_KP_5STATE"]


def spong(**overrides) -> AcrobotParams:
    """Spong's Acrobot (Spong 1995, Table 1): fixed pivot, no damping.

    m1 = m2 = 1 kg, l1 = 1 m, l2 = 2 m, lc1 = 0.5 m, lc2 = 1 m,
    I1 = 0.083 kg m^2, I2 = 0.33 kg m^2, g = 9.8 m/s^2.

    Args:
        **overrides: any AcrobotParams field (e.g. ``b2=0.1``).
    """
    return AcrobotParams(**{"r": 0.0, **overrides})


def wheeled(r: float, **overrides) -> AcrobotParams:
    """Spong's links with a massless rolling wheel of radius ``r`` on link 1.

    Args:
        r: wheel radius (m), ``r >= 0``; the paper's Fig. 3 uses 5/8 and 11/16 m.
        **overrides: any other AcrobotParams field.
    """
    if "r" in overrides:
        raise ValueError("wheeled: give the radius once, as the argument r")
    return AcrobotParams(**{**overrides, "r": r})


#: Force-loop rate of the tuned loop (1/s): the paper's ~10 Hz bandwidth (Sec. VI).
ROBOT_KP_FAST = 2 * math.pi * 10.0
#: Force-loop rate (1/s) implied by the printed 5-state LQR gains (Sec. IV/VII-A: "we turned
#: kp down significantly"); fitted in experiments/results/robot_fit/result.json (0.59 Hz).
ROBOT_KP_5STATE = 3.6835499141127914


def robot_actuator(kp: float = ROBOT_KP_FAST) -> PneumaticActuator:
    """The robot's pneumatic actuator (plausible values, see :func:`robot`).

    Args:
        kp: force-loop rate (1/s).
    """
    return PneumaticActuator(linkage=Linkage(**_ROBOT_LINKAGE), loop=ForceLoop(kp=kp))


def robot(kp: float = ROBOT_KP_FAST, **overrides) -> AcrobotParams:
    """The paper's pneumatic wheeled Acrobot (Figs. 1, 5, 6), with plausible fitted values.

    The paper prints no dimensions. This is a ~1 m aluminium lab robot: a 5 kg link 1 carrying
    a wheel/arc of radius r = 0.281 m (joint 2 sits 0.169 m above the contact point at upright,
    0.112 m below the wheel centre; link 1's centre of mass near the wheel centre, offset by
    alpha1), and a 5.6 kg body (centre of mass 0.10 m above joint 2, radius of gyration 0.30 m).
    Its unknowns (masses, centres of mass, inertias, damping, the 5-state loop rate and the
    cylinder offset) were fitted by bounded least squares through the differentiable LQR to the
    printed 5-state gains (Sec. IV; max |dK| = 0.126, rms 0.074, print rounding 0.05). The
    balance poses at q1 = 30, 45, 60 deg have q2 = 25.6, 23.3, 21.4 deg, inside the cylinder's
    stroke. Reasoning, bounds and identifiability: docs/robot.md and
    experiments/results/robot_fit/result.json.

    Args:
        kp: force-loop rate (1/s) of the actuator: by default the tuned 10 Hz loop of Sec. VI
            (:data:`ROBOT_KP_FAST`). The printed 5-state gains imply the slower loop
            :data:`ROBOT_KP_5STATE` (3.68 1/s).
        **overrides: any :class:`AcrobotParams` field (``actuator=`` replaces the actuator).

    Returns:
        AcrobotParams with ``actuator`` a :class:`PneumaticActuator`.
    """
    fields = {**_ROBOT_LINKS, "actuator": robot_actuator(kp)}
    return AcrobotParams(**{**fields, **overrides})


#: Config presets: ``[model] preset = "spong" | "wheeled" | "robot"``.
PRESETS = {"spong": spong, "wheeled": wheeled, "robot": robot}

# Adopted values: experiments/fit_robot.py -> experiments/results/robot_fit/result.json
# ("fitted": gains residual max |dK| = 0.126, rms 0.074 against a print rounding of 0.05).
# m1, k1 = sqrt(I1/m1) and lc1 ended on the bounds of the plausibility box (docs/robot.md).
_ROBOT_K1 = 0.1999999624538362  # m: radius of gyration of link 1 (bound of the box: 0.2 m)
_ROBOT_K2 = 0.2963563970699351  # m: radius of gyration of link 2
_ROBOT_LINKS = {
    "m1": 4.999999999999998,  # kg: wheel/arc, leg frame, cylinder barrel (bound of the box)
    "m2": 5.595225743614004,  # kg: body: valve, manifold, electronics
    "l1": 0.16868676490142814,  # m: contact point at upright (joint 1) to joint 2
    "l2": 0.6,  # m: drawing only
    "lc1": 0.02000009045260547,  # m: link-1 COM lies l1 - lc1 = 0.149 m from joint 2 ...
    "alpha1": 2.910229194838936,  # rad: ... at 166.7 deg: beyond joint 2, near the wheel centre
    "lc2": 0.09954967837720854,  # m
    "I1": 4.999999999999998 * _ROBOT_K1**2,  # kg m^2 (0.200)
    "I2": 5.595225743614004 * _ROBOT_K2**2,  # kg m^2 (0.491)
    "g": 9.8,  # m/s^2
    "r": 0.28054116421509784,  # m: wheel/arc radius; its centre lies 0.112 m beyond joint 2
    "b1": 0.6632887144462428,  # N m s/rad: rolling friction
    "b2": 2.07535211193044,  # N m s/rad: joint and cylinder-seal friction
}
# Cylinder linkage: mounts C = 0.08 m (link 2) and F = 0.25 m (link 1) as right triangles
# (C = hypot(A, B), F = hypot(D, E)) with d = 0.2 rad and the fitted offset a - d = 0.644 rad;
# S0 and stroke span q2 in [-0.2, 1.2] rad with 2 mm to spare at each end. Bore, rod, dead
# volumes, supply and valve are the Chambers defaults (27/10 mm, 6 bar, 4 g/s).
_ROBOT_LINKAGE = {
    "A": 0.059809866072512645,
    "B": 0.05312984020668706,
    "C": 0.08,
    "D": 0.049667332698765304,
    "E": 0.2450166444603104,
    "F": 0.25,
    "S0": 0.17907059074895915,
    "stroke": 0.10526085607479335,
    "q2_min": -0.2,
    "q2_max": 1.2,
}
