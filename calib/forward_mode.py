"""Exact first derivatives carried alongside values (forward-mode differentiation), vectorised.

A `Dual` holds the values v (N,) of one scalar quantity over N postures and its derivatives
d (N, K) by K chosen variables. Arithmetic and the few elementary functions the device model
needs (sin, cos, sqrt, arcsin, arctan2) apply the chain rule exactly, so the derivatives are the
analytic ones to rounding: no step size, no finite differences. Vectors and matrices are plain
Python lists of Duals (3 or 3x3), which keeps every operation a whole-array numpy operation.

What it is not: a general automatic-differentiation package. There are no second derivatives,
no broadcasting between Duals of different N or K, and no control flow on values.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


class Dual:
    """Values v (N,) and their derivatives d (N, K) by K variables."""

    __slots__ = ("d", "v")
    __array_ufunc__ = None  # ndarray op Dual defers to Dual's reflected operator

    def __init__(self, v: np.ndarray, d: np.ndarray) -> None:
        self.v = v
        self.d = d

    @classmethod
    def variable(cls, v: np.ndarray, k: int, n_vars: int) -> Dual:
        """The k-th of n_vars independent variables, with values v (N,)."""
        v = np.asarray(v, dtype=float)
        d = np.zeros((v.shape[0], n_vars))
        d[:, k] = 1.0
        return cls(v, d)

    @classmethod
    def constant(cls, v: np.ndarray, n_vars: int) -> Dual:
        """A quantity that depends on none of the variables."""
        v = np.asarray(v, dtype=float)
        return cls(v, np.zeros((v.shape[0], n_vars)))

    def __add__(self, o: Dual | float | np.ndarray) -> Dual:
        if isinstance(o, Dual):
            return Dual(self.v + o.v, self.d + o.d)
        return Dual(self.v + o, self.d)

    __radd__ = __add__

    def __sub__(self, o: Dual | float | np.ndarray) -> Dual:
        if isinstance(o, Dual):
            return Dual(self.v - o.v, self.d - o.d)
        return Dual(self.v - o, self.d)

    def __rsub__(self, o: float | np.ndarray) -> Dual:
        return Dual(o - self.v, -self.d)

    def __neg__(self) -> Dual:
        return Dual(-self.v, -self.d)

    def __mul__(self, o: Dual | float | np.ndarray) -> Dual:
        if isinstance(o, Dual):
            return Dual(self.v * o.v, self.d * o.v[:, None] + o.d * self.v[:, None])
        o = np.asarray(o, dtype=float)
        return Dual(self.v * o, self.d * (o[:, None] if o.ndim else o))

    __rmul__ = __mul__

    def __truediv__(self, o: Dual | float | np.ndarray) -> Dual:
        if isinstance(o, Dual):
            q = self.v / o.v
            return Dual(q, (self.d - o.d * q[:, None]) / o.v[:, None])
        o = np.asarray(o, dtype=float)
        return Dual(self.v / o, self.d / (o[:, None] if o.ndim else o))

    def __rtruediv__(self, o: float | np.ndarray) -> Dual:
        q = o / self.v
        return Dual(q, -self.d * (q / self.v)[:, None])


def sin(x: Dual) -> Dual:
    return Dual(np.sin(x.v), x.d * np.cos(x.v)[:, None])


def cos(x: Dual) -> Dual:
    return Dual(np.cos(x.v), -x.d * np.sin(x.v)[:, None])


def sqrt(x: Dual) -> Dual:
    r = np.sqrt(x.v)
    return Dual(r, x.d / (2.0 * r)[:, None])


def arcsin(x: Dual) -> Dual:
    return Dual(np.arcsin(x.v), x.d / np.sqrt(1.0 - x.v**2)[:, None])


def arctan2(y: Dual, x: Dual) -> Dual:
    r2 = x.v**2 + y.v**2
    return Dual(np.arctan2(y.v, x.v), (y.d * x.v[:, None] - x.d * y.v[:, None]) / r2[:, None])


Vec = list[Dual]
Mat = list[list[Dual]]


def matvec(a: Mat, b: Sequence[Dual]) -> Vec:
    """a b for a 3x3 matrix and a 3-vector of Duals."""
    return [a[i][0] * b[0] + a[i][1] * b[1] + a[i][2] * b[2] for i in range(3)]


def matmul(a: Mat, b: Mat) -> Mat:
    """a b for 3x3 matrices of Duals."""
    return [
        [a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j] for j in range(3)]
        for i in range(3)
    ]


def transpose(a: Mat) -> Mat:
    return [[a[j][i] for j in range(3)] for i in range(3)]


def rot_x(c: Dual, s: Dual, zero: Dual, one: Dual) -> Mat:
    """Rotation about x from its cosine and sine."""
    return [[one, zero, zero], [zero, c, -s], [zero, s, c]]


def rot_y(c: Dual, s: Dual, zero: Dual, one: Dual) -> Mat:
    """Rotation about y from its cosine and sine."""
    return [[c, zero, s], [zero, one, zero], [-s, zero, c]]


def rot_z(c: Dual, s: Dual, zero: Dual, one: Dual) -> Mat:
    """Rotation about z from its cosine and sine."""
    return [[c, -s, zero], [s, c, zero], [zero, zero, one]]


def axis_rotation(k: Sequence[Dual], c: Dual, s: Dual, zero: Dual, one: Dual) -> Mat:
    """Rotation about the unit axis k (3 Duals) from the angle's cosine and sine (Rodrigues)."""
    v = 1.0 - c
    return [
        [c + v * k[0] * k[0], v * k[0] * k[1] - s * k[2], v * k[0] * k[2] + s * k[1]],
        [v * k[1] * k[0] + s * k[2], c + v * k[1] * k[1], v * k[1] * k[2] - s * k[0]],
        [v * k[2] * k[0] - s * k[1], v * k[2] * k[1] + s * k[0], c + v * k[2] * k[2]],
    ]


def rotation_vector(r: Sequence[Dual], one: Dual) -> Mat:
    """The rotation exp([r]x) of a small rotation vector r (3 Duals, |r| below 0.2 rad):
    I + A [r]x + B [r]x^2 with A = sin t / t, B = (1 - cos t) / t^2 by their series in t^2
    (truncation below 1e-12), so that it and its derivatives are exact at r = 0 too."""
    t2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
    a = 1.0 - t2 * (1.0 / 6 - t2 * (1.0 / 120 - t2 * (1.0 / 5040 - t2 / 362880)))
    b = 0.5 - t2 * (1.0 / 24 - t2 * (1.0 / 720 - t2 * (1.0 / 40320 - t2 / 3628800)))
    x, y, z = r
    k = [[one * 0.0, -z, y], [z, one * 0.0, -x], [-y, x, one * 0.0]]
    k2 = matmul(k, k)
    return [
        [(one if i == j else one * 0.0) + a * k[i][j] + b * k2[i][j] for j in range(3)]
        for i in range(3)
    ]


def stack(xs: Sequence[Dual]) -> tuple[np.ndarray, np.ndarray]:
    """Values (N, n) and derivatives (N, n, K) of a sequence of Duals."""
    return np.stack([x.v for x in xs], axis=1), np.stack([x.d for x in xs], axis=1)
