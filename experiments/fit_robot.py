"""Fit the robot's unknown parameters to the LQR gains printed in the paper.

The paper (Sec. IV, VII-A) prints the 5-state LQR gains for Q = diag(15, 15, 1, 1, 1), R = 0.1
at the set points q1 = 30, 45, 60 deg, but no dimensions. This script fits the parameters the
gains can see, through the differentiable LQR (``jaxacrobot.control.designs.robot_lqr``: equilibrium ->
``jax.jacfwd`` linearization -> implicitly differentiated Riccati solve), by bounded
least squares (scipy ``least_squares``, Jacobian by ``jax.jacrev``), from several starts.
It then reports

* the residual (gains are printed to 0.1, so a rounding-level fit has |dK| <= 0.05);
* identifiability: singular values of the scaled Jacobian and the directions the gains do not
  pin down;
* the unconstrained optimum in the 13 parameter combinations the gains depend on, to show
  what the physical bounds cost;
* the 4-state gain [11.93 17.26 6.58 4.0716] (no Q, R printed): the Kalman return-difference
  test of LQR optimality on the fitted model, and the diagonal Q (R = 0.1) that reproduces it.

Usage::

    python experiments/fit_robot.py [--starts N] [--out DIR]   # fit, writes result.json
    python experiments/fit_robot.py --verify                   # recompute at robot(), compare

Writes ``experiments/results/robot_fit/result.json`` (small JSON).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy.optimize as so  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from jaxacrobot.control.lqr import lqr  # noqa: E402
from jaxacrobot.model import pneumatic as pn  # noqa: E402
from jaxacrobot.model.equilibria import equilibrium  # noqa: E402
from jaxacrobot.model.params import AcrobotParams  # noqa: E402
from jaxacrobot.control.designs import PAPER_Q5, PAPER_R5, robot_lqr  # noqa: E402

OUT_DEFAULT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "robot_fit")

# ---- the paper's numbers -----------------------------------------------------------------
SET_POINTS_DEG = (30.0, 45.0, 60.0)
K5_PAPER = np.array([
    [46.0, 64.0, 25.5, 15.7, 3.5],
    [49.0, 68.6, 25.2, 16.0, 3.7],
    [50.8, 71.1, 25.1, 16.1, 3.8],
])
K4_PAPER = np.array([11.93, 17.26, 6.58, 4.0716])  # Sec. VII-A, no Q, R printed; q1 = 45 deg
PRINT_STEP = 0.1  # gains printed to one decimal: rounding error up to 0.05

# ---- fixed by design / measurement (see docs/robot.md) ---------------------------------------
FIXED = {
    "l2": 0.6,  # m: drawing only
    "g": 9.8,
}
# cylinder mounts (m): C on link 2, F on link 1; the angular offset a - d is fitted
CYL = {"C": 0.08, "F": 0.25, "d": 0.2}

# fitted: name, lower, upper, start. The bounds are the plausibility box of a ~1 m aluminium
# lab robot (docs/robot.md); the start is the optimum of an earlier multi-start run.
FREE = (
    ("m1", 1.0, 5.0, 5.0),  # kg: wheel/arc, leg frame, cylinder barrel
    ("m2", 1.0, 8.0, 4.34),  # kg: body with valve, manifold, electronics
    ("l1", 0.10, 0.70, 0.172),  # m: contact point at upright (joint 1) to joint 2
    ("r", 0.05, 0.80, 0.301),  # m: wheel/arc radius
    ("lc1", 0.02, 0.70, 0.02),  # m: link-1 centre of mass lies l1 - lc1 from joint 2 ...
    ("alpha1", -math.pi, math.pi, 2.917),  # rad: ... at this angle off the link axis
    ("lc2", 0.02, 0.60, 0.128),  # m
    ("k1", 0.03, 0.20, 0.2),  # m: radius of gyration of link 1 about its centre of mass
    ("k2", 0.03, 0.40, 0.331),  # m: radius of gyration of link 2
    ("b1", 0.0, 10.0, 0.666),  # N m s/rad: rolling friction
    ("b2", 0.0, 10.0, 2.08),  # N m s/rad: joint and cylinder seal friction
    ("kp", 0.5, 200.0, 3.68),  # 1/s: force-loop rate of the 5-state design
    ("cyl_offset", 0.3, 2.4, 0.636),  # rad: a - d, keeps s = q2 + a - d well inside (0, pi)
)
NAMES = tuple(f[0] for f in FREE)
LINK_NAMES = ("m1", "m2", "l1", "r", "lc1", "alpha1", "lc2", "b1", "b2")


def link_fields(d):
    """AcrobotParams fields from a fitted-name dict (inertias from radii of gyration)."""
    out = {k: d[k] for k in LINK_NAMES}
    out["I1"] = d["m1"] * d["k1"] ** 2
    out["I2"] = d["m2"] * d["k2"] ** 2
    return out
LO = np.array([f[1] for f in FREE])
HI = np.array([f[2] for f in FREE])
X0 = np.array([f[3] for f in FREE])


def actuator_fields(cyl_offset, q2_lo=-0.2, q2_hi=1.2, kp=6.0, validate=False):
    """Actuator dict for a cylinder offset; stroke and S0 span the q2 working range."""
    C, F, d = CYL["C"], CYL["F"], CYL["d"]
    a = cyl_offset + d
    fields = dict(A=C * jnp.sin(a), B=C * jnp.cos(a), C=C, D=F * np.sin(d), E=F * np.cos(d), F=F, kp=kp)
    if validate:
        S = lambda q2: math.sqrt(C**2 + F**2 - 2 * C * F * math.cos(q2 + cyl_offset))
        S_lo, S_hi = sorted((S(q2_lo), S(q2_hi)))
        fields.update(S0=S_lo - 0.002, stroke=S_hi - S_lo + 0.004, q2_min=q2_lo, q2_max=q2_hi)
        fields = {k: float(v) for k, v in fields.items()}
    return fields


def actuator_of(fields: dict) -> pn.PneumaticActuator:
    """The example actuator with the given linkage fields and loop rate (traced values are not checked)."""
    base = pn.PneumaticActuator()
    names = {f.name for f in dataclasses.fields(pn.Linkage)}
    linkage = dataclasses.replace(base.linkage, **{k: v for k, v in fields.items() if k in names})
    return pn.PneumaticActuator(linkage=linkage, chambers=base.chambers,
                                loop=dataclasses.replace(base.loop, kp=fields["kp"]))


def params_from(theta) -> AcrobotParams:
    """AcrobotParams for a fitted vector (theta may be traced: the constructors skip their checks)."""
    d = dict(zip(NAMES, theta))
    act = actuator_of(actuator_fields(d["cyl_offset"], kp=d["kp"]))
    return AcrobotParams(**{**FIXED, **link_fields(d), "actuator": act})


def gains5(p):
    return jnp.stack([robot_lqr(p, math.radians(q), "lag").K for q in SET_POINTS_DEG])


def residuals(theta):
    """Gain errors in units of the print rounding half-step (0.05), (15,)."""
    return ((gains5(params_from(theta)) - K5_PAPER) / (PRINT_STEP / 2)).ravel()


# The gains leave directions of the parameters (nearly) free (see "identifiability" in the
# result): a weak prior on the masses picks one point of that valley reproducibly. Its weight
# makes a factor-2 change in a mass cost less than 0.02 rounding units squared.
MASS_PRIOR = {"m1": 4.0, "m2": 4.0}
PRIOR_WEIGHT = 0.2


def objective(theta):
    """Gain residuals followed by the weak mass prior, (15 + 2,)."""
    d = dict(zip(NAMES, theta))
    prior = jnp.stack([PRIOR_WEIGHT * jnp.log(d[k] / v) for k, v in MASS_PRIOR.items()])
    return jnp.concatenate([residuals(theta), prior])


# ---- unconstrained reference: the 13 combinations the 5-state gains depend on --------------

COMBO_NAMES = ("r", "ell", "a", "J2", "h1", "h2", "Mt", "Jt", "kp", "b1", "b2", "cyl_c", "cyl_off")


def combos_of(p: AcrobotParams, cyl_offset: float) -> np.ndarray:
    """Combinations: r, ell = l1 - r, a = m2 lc2, J2 = m2 lc2^2 + I2, h1 = m1 ux + m2 ell,
    h2 = m1 uy, Mt = m1 + m2, Jt = I1 + m1 (ux^2 + uy^2) + m2 ell^2, kp, b1, b2, C/F, a - d."""
    rho = p.l1 - p.lc1
    ux = (p.l1 - p.r) - rho * math.cos(p.alpha1)
    uy = -rho * math.sin(p.alpha1)
    ell = p.l1 - p.r
    return np.array([
        p.r, ell, p.m2 * p.lc2, p.m2 * p.lc2**2 + p.I2, p.m1 * ux + p.m2 * ell, p.m1 * uy,
        p.m1 + p.m2, p.I1 + p.m1 * (ux**2 + uy**2) + p.m2 * ell**2, p.actuator.kp, p.b1, p.b2,
        p.actuator.C / p.actuator.F, cyl_offset,
    ])


def _combo_gains(c, g=9.8):
    """5-state gains from the combinations (closed-form linearization, same model)."""
    r, ell, a, J2, h1, h2, Mt, Jt, kp, b1, b2, rho, off = c
    Ks = []
    for q in SET_POINTS_DEG:
        q1 = math.radians(q)
        s1, c1 = jnp.sin(q1), jnp.cos(q1)
        cphi = -(h1 * c1 - h2 * s1) / a
        phi = jnp.arccos(cphi)
        q2 = phi - q1
        s12, c2 = jnp.sin(phi), jnp.cos(q2)
        M12 = a * (r * s12 + ell * c2) + J2
        M11 = Mt * r**2 + 2 * r * (h1 * s1 + h2 * c1) + Jt + 2 * a * (r * s12 + ell * c2) + J2
        M = jnp.array([[M11, M12], [M12, J2]])
        G = jnp.array([[-g * (h1 * s1 + h2 * c1) - g * a * s12, -g * a * s12], [-g * a * s12, -g * a * s12]])
        tau = g * a * cphi
        Mi = jnp.linalg.inv(M)
        s = q2 + off
        S = jnp.sqrt(rho**2 + 1 - 2 * rho * jnp.cos(s))
        J = rho * jnp.sin(s) / S
        dJ = (rho * jnp.cos(s) - J**2) / S
        A = (jnp.zeros((5, 5)).at[0, 2].set(1.0).at[1, 3].set(1.0).at[2:4, 0:2].set(-Mi @ G)
             .at[2:4, 2:4].set(-Mi @ jnp.diag(jnp.stack([b1, b2]))).at[2:4, 4].set(Mi[:, 1])
             .at[4, 4].set(-kp).at[4, 3].set(tau * dJ / J))
        B = jnp.zeros((5, 1)).at[4, 0].set(kp)
        Ks.append(lqr(A, B, jnp.diag(jnp.asarray(PAPER_Q5)), jnp.array([[PAPER_R5]])).K[0])
    return jnp.stack(Ks)


# ---- the fit ------------------------------------------------------------------------------


def _solve(res, jac, x0, lo, hi, max_nfev=200):
    f = lambda t: np.nan_to_num(np.asarray(res(jnp.asarray(t))), nan=1e4, posinf=1e4, neginf=-1e4)
    J = lambda t: np.nan_to_num(np.asarray(jac(jnp.asarray(t))))
    return so.least_squares(f, np.clip(x0, lo + 1e-9, hi - 1e-9), jac=J, bounds=(lo, hi),
                            method="trf", x_scale="jac", max_nfev=max_nfev)


def fit(starts: int = 4, seed: int = 0):
    res = jax.jit(objective)
    jac = jax.jit(jax.jacrev(objective))
    rng = np.random.default_rng(seed)
    best = None
    for k in range(starts):
        while True:  # starts without a balance point at some set point are resampled
            x0 = X0 if k == 0 else LO + (HI - LO) * rng.uniform(0.05, 0.95, len(X0))
            if np.all(np.isfinite(np.asarray(res(jnp.asarray(x0))))):
                break
        sol = _solve(res, jac, x0, LO, HI)
        print(f"  start {k}: cost {sol.cost:.4g}", flush=True)
        if best is None or sol.cost < best.cost:
            best = sol
    return best, res, jac


def identifiability(jac, theta):
    """SVD of the Jacobian with each parameter scaled by its value (relative sensitivities)."""
    J = np.asarray(jac(jnp.asarray(theta)))
    scale = np.where(np.abs(theta) > 1e-3, np.abs(theta), 1.0)
    U, s, Vt = np.linalg.svd(J * scale, full_matrices=False)
    keep = s > 1e-10 * s[0]
    # covariance of theta for unit residual noise, restricted to the informative directions
    Vs = Vt[keep] / (s[keep][:, None] / 1.0)
    cov = (Vs.T @ Vs) * np.outer(scale, scale)
    return s, Vt, cov


def unconstrained_combos(c0):
    res = jax.jit(lambda c: ((_combo_gains(c) - K5_PAPER) / (PRINT_STEP / 2)).ravel())
    jac = jax.jit(jax.jacrev(lambda c: ((_combo_gains(c) - K5_PAPER) / (PRINT_STEP / 2)).ravel()))
    lo = np.array([0, -3, 1e-3, 1e-3, -5, -5, 0.1, 0.0, 0.1, 0, 0, 0.02, -math.pi])
    hi = np.array([3, 3, 5, 5, 5, 5, 50, 20, 500, 20, 20, 50, math.pi])
    sol = _solve(res, jac, c0, lo, hi, max_nfev=400)
    return sol


def return_difference_min(A, B, K, w=np.logspace(-3, 4, 4000)):
    """min over w of |1 + K (jwI - A)^{-1} B|: >= 1 is necessary and sufficient for K to be
    LQR-optimal for some Q >= 0 and R > 0 (single input, Kalman 1964), given A - BK stable."""
    A, B, K = (np.asarray(v) for v in (A, B, K))
    n = A.shape[0]
    vals = [abs(1 + (K @ np.linalg.solve(1j * wi * np.eye(n) - A, B)).item()) for wi in w]
    i = int(np.argmin(vals))
    return float(vals[i]), float(w[i])


def diagonal_weights_for_k4(p, q1):
    """Diagonal Q (R = 0.1) whose 4-state LQR reproduces the paper's 4-state gain, if any."""
    def gain(logq):
        return robot_lqr(p, q1, "ideal", Q=jnp.exp(logq), R=0.1).K

    res = jax.jit(lambda lq: (gain(lq) - K4_PAPER) / jnp.abs(K4_PAPER))
    jac = jax.jit(jax.jacrev(lambda lq: (gain(lq) - K4_PAPER) / jnp.abs(K4_PAPER)))
    lo, hi = np.full(4, -25.0), np.full(4, 12.0)
    best = None
    for x0 in (np.log([15, 15, 1, 1]), np.log([1, 1, 0.1, 0.1]), np.log([50, 50, 1, 0.1])):
        sol = _solve(res, jac, x0, lo, hi, max_nfev=300)
        if best is None or sol.cost < best.cost:
            best = sol
    return best, np.asarray(gain(jnp.asarray(best.x)))


def report(theta, res, jac):
    p = params_from(jnp.asarray(theta))
    K = np.asarray(gains5(p))
    dK = K - K5_PAPER
    s, Vt, cov = identifiability(jac, theta)
    thr = 1e-2 * s[0]
    weak = [
        {"singular_value": float(s[i]),
         "direction": {n: round(float(v), 3) for n, v in zip(NAMES, Vt[i]) if abs(v) > 0.15}}
        for i in range(len(s)) if s[i] < thr
    ]
    std = np.sqrt(np.maximum(np.diag(cov), 0))
    d = dict(zip(NAMES, (float(v) for v in theta)))
    act = actuator_fields(d["cyl_offset"], kp=d["kp"], validate=True)
    eqs = []
    pp = dataclasses.replace(
        AcrobotParams(**{**FIXED, **{k: float(v) for k, v in link_fields(d).items()}}),
        actuator=actuator_of(act))
    for q in SET_POINTS_DEG:
        x_eq, tau = equilibrium(pp, math.radians(q))
        x = float(pn.piston_position(pp.actuator, x_eq[1]))
        eqs.append({"q1_deg": q, "q2_deg": float(np.degrees(x_eq[1])), "tau_eq": float(tau),
                    "piston_x": x, "moment_arm_J": float(pn.moment_arm(pp.actuator, x_eq[1]))})
    # 4-state gain analysis at 45 deg
    q45 = math.radians(45.0)
    d4 = robot_lqr(pp, q45, "ideal")
    A4, B4 = np.asarray(d4.A), np.asarray(d4.B)
    cl = np.linalg.eigvals(A4 - B4 @ K4_PAPER[None])
    rd, rd_w = return_difference_min(A4, B4, K4_PAPER)
    qsol, k4fit = diagonal_weights_for_k4(pp, q45)
    return pp, {
        "residual": {
            "K_fit": K.round(4).tolist(),
            "K_paper": K5_PAPER.tolist(),
            "dK": dK.round(4).tolist(),
            "max_abs_dK": float(np.max(np.abs(dK))),
            "rms_dK": float(np.sqrt(np.mean(dK**2))),
            "print_rounding": PRINT_STEP / 2,
        },
        "fitted": {n: float(v) for n, v in zip(NAMES, theta)},
        "fitted_std": {
            "note": "1 sigma for independent gain errors of 0.05 (the rounding half-step); "
                    "directions with singular value < 1e-10 (no information at all) are left out",
            **{n: float(v) for n, v in zip(NAMES, std)},
        },
        "fixed": {**FIXED, "cylinder": CYL},
        "actuator": act,
        "equilibria": eqs,
        "identifiability": {
            "note": "singular values of d(residual)/d(log theta) (each parameter scaled by its "
                "value), residual unit 0.05; weak directions: singular value < 1 % of the largest",
            "singular_values": [float(v) for v in s],
            "weak_directions": weak,
        },
        "k4": {
            "K_paper": K4_PAPER.tolist(),
            "closed_loop_poles_on_fit": [[float(z.real), float(z.imag)] for z in cl],
            "stabilizes_fitted_model": bool(np.all(cl.real < 0)),
            "return_difference_min": rd,
            "return_difference_argmin_rad_s": rd_w,
            "lqr_optimal_for_some_Q_R": bool(rd >= 1 - 1e-6 and np.all(cl.real < 0)),
            "diagonal_Q_R0.1": [float(v) for v in np.exp(qsol.x)],
            "diagonal_fit_K": k4fit.round(4).tolist(),
            "diagonal_fit_max_rel_err": float(np.max(np.abs(k4fit - K4_PAPER) / np.abs(K4_PAPER))),
        },
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--starts", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default=OUT_DEFAULT)
    ap.add_argument("--verify", action="store_true",
                    help="recompute the gains of robot(kp=ROBOT_KP_5STATE) and compare to result.json")
    args = ap.parse_args(argv)
    path = os.path.join(args.out, "result.json")
    if args.verify:
        from jaxacrobot.model.presets import ROBOT_KP_5STATE, robot
        with open(path) as fh:
            saved = json.load(fh)
        K = np.asarray(gains5(robot(kp=ROBOT_KP_5STATE)))
        diff = float(np.max(np.abs(K - np.asarray(saved["residual"]["K_fit"]))))
        print(json.dumps({"max_abs_diff_vs_saved": diff, "max_abs_dK_vs_paper":
                          float(np.max(np.abs(K - K5_PAPER)))}))
        return 0 if diff < 1e-3 else 1
    t0 = time.time()
    sol, _, _ = fit(args.starts, args.seed)
    pp, rep = report(sol.x, jax.jit(residuals), jax.jit(jax.jacrev(residuals)))
    rep["mass_prior"] = {"centre_kg": MASS_PRIOR, "weight": PRIOR_WEIGHT}
    uc = unconstrained_combos(combos_of(pp, float(sol.x[NAMES.index("cyl_offset")])))
    uc_K = np.asarray(_combo_gains(jnp.asarray(uc.x)))
    rep["unconstrained_combinations"] = {
        "names": list(COMBO_NAMES),
        "at_fit": combos_of(pp, float(sol.x[NAMES.index("cyl_offset")])).round(5).tolist(),
        "optimum": np.asarray(uc.x).round(5).tolist(),
        "max_abs_dK": float(np.max(np.abs(uc_K - K5_PAPER))),
        "rms_dK": float(np.sqrt(np.mean((uc_K - K5_PAPER) ** 2))),
    }
    rep["seconds"] = round(time.time() - t0, 1)
    os.makedirs(args.out, exist_ok=True)
    with open(path, "w") as fh:
        json.dump(rep, fh, indent=1)
    print(json.dumps({"max_abs_dK": rep["residual"]["max_abs_dK"], "rms_dK": rep["residual"]["rms_dK"],
                      "fitted": rep["fitted"]}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
