"""Generalized plants for checking ``hinfsyn`` against SLICOT's SB10AD (python-control).

``SUITE`` maps a name to a function returning ``(control.StateSpace, nmeas, ncon)``:
python-control's own ``hinfsyn``/``mixsyn`` test plants, SLICOT's SB10AD documentation
example, mixed-sensitivity plants (``control.augw``) whose weight poles span 4 to 7 decades,
random plants (stable and unstable, ``D11 != 0``, several measurements and controls) and
plants with lightly damped or near-imaginary-axis modes. Shared by tests/test_hinf.py and
experiments/benchmarks/hinf.py.
"""

import control
import numpy as np

s = control.tf("s")


def pc_robust_test():
    """python-control's robust_test.py / slycot's test_sb10ad plant (gamma_opt = 0)."""
    return control.ss(-1, [[1, 1]], [[1], [1]], [[0, 1], [1, 0]]), 1, 1


def pc_mixsyn_sp211():
    """python-control's mixsyn test: Skogestad & Postlethwaite Example 2.11 (gamma ~ 1.37)."""
    g = 200 / (10 * s + 1) / (0.05 * s + 1) ** 2
    w1 = (s / 1.5 + 10) / (s + 10 * 1e-4)
    w2 = control.tf(1, 1)
    return control.augw(control.ss(g), control.ss(w1), control.ss(w2)), 1, 1


def pc_mixsyn_w123():
    """python-control's augw W1, W2, W3 SISO case, with biproper weights so D12 has full rank."""
    g = control.ss(control.tf([1], [1, 2, 1]))
    w1 = control.ss(control.tf([0.5, 2], [1, 0.02]))
    w2 = control.ss(control.tf([1, 1], [0.01, 1]) * 0.1)
    w3 = control.ss(control.tf([1, 0.5], [0.05, 1]))
    return control.augw(g, w1, w2, w3), 1, 1


def sb10ad_doc():
    """SLICOT's SB10AD documentation example (n = 6, 2 controls, 2 measurements)."""
    A = np.array([
        [-1.0, 0.0, 4.0, 5.0, -3.0, -2.0],
        [-2.0, 4.0, -7.0, -2.0, 0.0, 3.0],
        [-6.0, 9.0, -5.0, 0.0, 2.0, -1.0],
        [-8.0, 4.0, 7.0, -1.0, -3.0, 0.0],
        [2.0, 5.0, 8.0, -9.0, 1.0, -4.0],
        [3.0, -5.0, 8.0, 0.0, 2.0, -6.0],
    ])
    B = np.array([
        [-3.0, -4.0, -2.0, 1.0, 0.0],
        [2.0, 0.0, 1.0, -5.0, 2.0],
        [-5.0, -7.0, 0.0, 7.0, -2.0],
        [4.0, -6.0, 1.0, 1.0, -2.0],
        [-3.0, 9.0, -8.0, 0.0, 5.0],
        [1.0, -2.0, 3.0, -6.0, -2.0],
    ])
    C = np.array([
        [1.0, -1.0, 2.0, -4.0, 0.0, -3.0],
        [-3.0, 0.0, 5.0, -1.0, 1.0, 1.0],
        [-7.0, 5.0, 0.0, -8.0, 2.0, -2.0],
        [9.0, -3.0, 4.0, 0.0, 3.0, 7.0],
        [0.0, 1.0, -2.0, 1.0, -6.0, -2.0],
    ])
    D = np.array([
        [1.0, -2.0, -3.0, 0.0, 0.0],
        [0.0, 4.0, 0.0, 1.0, 0.0],
        [5.0, -3.0, -4.0, 0.0, 1.0],
        [0.0, 1.0, 0.0, 1.0, -3.0],
        [0.0, 0.0, 1.0, 7.0, 1.0],
    ])
    return control.ss(A, B, C, D), 2, 2


def augw_plant():
    """Mixed sensitivity: biproper non-minimum-phase unstable G (D11, D22 != 0)."""
    G = control.ss((s - 3) * (s + 5) / ((s - 1) * (s + 4)))
    W1 = control.ss((0.5 * s + 2) / (s + 0.02))
    W2 = control.ss(control.tf([0.1], [1]))
    return control.augw(G, W1, W2), 1, 1


def stiff_mixsyn(decades):
    """5-state S/KS/T mixed sensitivity whose weight poles span ``decades`` decades
    (a low-frequency S weight pole at 1e-2, a KS roll-off pole at ``10**(decades - 2)``)."""
    lo, hi = 1e-2, 10.0 ** (decades - 2)
    g = control.ss(10 / ((s + 1) * (0.2 * s + 1)))
    w1 = control.ss((s / 2 + 1) / (s + lo))
    w2 = control.ss(0.1 * (s + 1) / (s / hi + 1))
    w3 = control.ss((s / 5 + 0.1) / (s / (0.1 * hi) + 1))
    return control.augw(g, w1, w2, w3), 1, 1


def random_plant(seed, n=5, m1=3, m2=2, p1=3, p2=2, stable=False, d11=0.3):
    """Random generalized plant with all of D11, D12, D21, D22 nonzero and unscaled."""
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    if stable:
        A = A - (np.max(np.linalg.eigvals(A).real) + 0.5) * np.eye(n)
    B = rng.normal(size=(n, m1 + m2))
    C = rng.normal(size=(p1 + p2, n))
    D = rng.normal(size=(p1 + p2, m1 + m2))
    D[:p1, :m1] *= d11
    return control.ss(A, B, C, D), p2, m2


def lightly_damped(zeta):
    """Two flexible modes (damping ``zeta``, at 1 and 20 rad/s) behind a rigid-body-like pole,
    with S/KS weighting: Hamiltonian eigenvalues near the imaginary axis."""
    g = control.ss(5 / (s + 0.1) * 1 / (s**2 + 2 * zeta * s + 1) * 400 / (s**2 + 2 * zeta * 20 * s + 400))
    w1 = control.ss((s / 2 + 0.5) / (s + 0.005))
    w2 = control.ss(0.05 * (s + 2) / (s / 200 + 1))
    return control.augw(g, w1, w2), 1, 1


def near_axis():
    """An unstable mode at 1e-6 and an undamped-ish oscillator at 3 rad/s (Re = -1e-4)."""
    A = np.array([
        [1e-6, 0.0, 0.0, 0.0],
        [0.0, -1e-4, 3.0, 0.0],
        [0.0, -3.0, -1e-4, 0.0],
        [0.0, 0.0, 0.0, -2.0],
    ])
    B1 = np.array([[1.0, 0.0], [0.0, 0.3], [0.5, 0.0], [0.0, 1.0]])
    B2 = np.array([[1.0], [0.0], [1.0], [0.5]])
    C1 = np.array([[1.0, 0.5, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    D12 = np.array([[0.0], [1.0]])
    C2 = np.array([[1.0, 1.0, 0.2, 1.0]])
    D21 = np.array([[0.0, 1.0]])
    B = np.hstack([B1, B2])
    C = np.vstack([C1, C2])
    D = np.block([[np.zeros((2, 2)), D12], [D21, np.zeros((1, 1))]])
    return control.ss(A, B, C, D), 1, 1


SUITE = {
    "pc_robust_test": pc_robust_test,
    "pc_mixsyn_sp211": pc_mixsyn_sp211,
    "pc_mixsyn_w123": pc_mixsyn_w123,
    "sb10ad_doc": sb10ad_doc,
    "augw": augw_plant,
    **{f"stiff_{k}dec": (lambda k=k: stiff_mixsyn(k)) for k in (4, 5, 6, 7)},
    "random_unstable_0": lambda: random_plant(0),
    "random_unstable_1": lambda: random_plant(1),
    "random_stable_2": lambda: random_plant(2, stable=True),
    "random_stable_3": lambda: random_plant(3, n=6, m1=4, m2=3, p1=4, p2=3, stable=True),
    "random_unstable_4": lambda: random_plant(4, n=7, m1=4, m2=2, p1=3, p2=3, d11=1.0),
    "random_siso_5": lambda: random_plant(5, n=3, m1=1, m2=1, p1=1, p2=1),
    "damped_1e-2": lambda: lightly_damped(1e-2),
    "damped_1e-3": lambda: lightly_damped(1e-3),
    "near_axis": near_axis,
}
