"""Derive the polynomial coefficients of :mod:`jaxacrobot.model.trig` (standard library only).

``sin r = r + r^3 S(r^2)`` and ``cos r = 1 + r^2 C(r^2)`` on ``|r| <= pi/4``: S (degree 5)
and C (degree 6) interpolate ``(sin r - r) / r^3`` and ``(cos r - 1) / r^2`` at the
Chebyshev nodes of ``z = r^2`` in ``[0, (pi/4)^2]`` (near-minimax), with 60-digit decimal
sines and cosines and an exact rational solve, then rounded to float64. Prints the
coefficients and the largest relative truncation error of the float64 coefficients
(evaluated exactly) on 400 points of ``(0, pi/4]``.

    python experiments/trig_coefficients.py
"""

import math
from decimal import Decimal, getcontext
from fractions import Fraction

getcontext().prec = 60
PI = Decimal("3.14159265358979323846264338327950288419716939937510582097494459")
H = (PI / 4) ** 2


def _series(x, first, start):
    # sum of (-1)^n x^(2n + start) / (2n + start)!, n >= 0
    s = t = first
    n = 1
    while abs(t) > Decimal(10) ** -58:
        t = -t * x * x / ((2 * n + start - 1) * (2 * n + start))
        s += t
        n += 1
    return s


def dsin(x: Decimal) -> Decimal:
    return _series(x, x, 1)


def dcos(x: Decimal) -> Decimal:
    return _series(x, Decimal(1), 0)


def _solve(A, b):
    n = len(b)
    for i in range(n):
        p = max(range(i, n), key=lambda r: abs(A[r][i]))
        A[i], A[p], b[i], b[p] = A[p], A[i], b[p], b[i]
        for r in range(i + 1, n):
            m = A[r][i] / A[i][i]
            A[r] = [a - m * c for a, c in zip(A[r], A[i])]
            b[r] -= m * b[i]
    x = [Fraction(0)] * n
    for i in reversed(range(n)):
        x[i] = (b[i] - sum(A[i][j] * x[j] for j in range(i + 1, n))) / A[i][i]
    return x


def fit(f, n):
    """Ascending float64 coefficients of the degree n-1 interpolant of f at n Chebyshev nodes of [0, H]."""
    nodes = [H / 2 * (1 - Decimal(math.cos((2 * k + 1) * math.pi / (2 * n)))) for k in range(n)]
    A = [[Fraction(z) ** j for j in range(n)] for z in nodes]
    return tuple(float(c) for c in _solve(A, [Fraction(f(z)) for z in nodes]))


def sin_coefficients():
    return fit(lambda z: (dsin(z.sqrt()) - z.sqrt()) / z.sqrt() ** 3, 6)


def cos_coefficients():
    return fit(lambda z: (dcos(z.sqrt()) - 1) / z, 7)


def max_relative_error(coefs, exact, assemble, points=400):
    worst = Decimal(0)
    for k in range(1, points + 1):
        r = PI / 4 * k / points
        poly = sum(Decimal(c) * (r * r) ** j for j, c in enumerate(coefs))
        worst = max(worst, abs((assemble(r, poly) - exact(r)) / exact(r)))
    return float(worst)


if __name__ == "__main__":
    S, C = sin_coefficients(), cos_coefficients()
    print("S =", S)
    print("C =", C)
    print("sin: max relative truncation error %.2e" % max_relative_error(S, dsin, lambda r, p: r + r**3 * p))
    print("cos: max relative truncation error %.2e" % max_relative_error(C, dcos, lambda r, p: 1 + r * r * p))
