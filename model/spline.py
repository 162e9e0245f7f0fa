"""Tensor-product uniform cubic B-splines in three dimensions, as numba kernels.

Not-a-knot ends (C2, fourth order); a lookup takes 64 coefficients. The kernels take
the grid as one parameter vector (origins and spacings of the three axes, and the
film table's extrapolation parameters) to keep numba signatures short and to let a
simulation pass a table as plain arrays.
"""
from __future__ import annotations

import numpy as np
from numba import njit


def _bspline_inverse(n: int) -> np.ndarray:
    """Matrix mapping n uniform samples to the n + 2 coefficients of their
    not-a-knot uniform cubic B-spline interpolant."""
    a = np.zeros((n + 2, n + 2))
    for i in range(n):  # S(x_i) = (c_{i-1} + 4 c_i + c_{i+1}) / 6
        a[i, i : i + 3] = (1 / 6, 4 / 6, 1 / 6)
    # Not-a-knot: the third derivative is continuous at x_1 and x_{n-2}.
    stencil = (-1.0, 4.0, -6.0, 4.0, -1.0)
    a[n, 0:5] = stencil
    a[n + 1, n - 3 : n + 2] = stencil
    rhs = np.zeros((n + 2, n))
    rhs[:n, :n] = np.eye(n)
    return np.linalg.solve(a, rhs)


def spline_coefficients(values: np.ndarray) -> np.ndarray:
    """Tensor-product not-a-knot cubic B-spline coefficients of a 3-D grid of samples."""
    c = np.asarray(values, dtype=float)
    for axis in range(3):
        m = _bspline_inverse(c.shape[axis])
        c = np.moveaxis(np.tensordot(m, c, axes=([1], [axis])), 0, axis)
    return np.ascontiguousarray(c)


# Layout of the parameter vector the kernels take (one array keeps numba
# signatures short and lets the simulated rig pass the table as plain arrays).
P_X0, P_DX, P_Y0, P_DY, P_Z0, P_DZ, P_HMIN, P_HMAX, P_PMAX, P_OMEGA_S, P_HS0, P_HS1, P_KIND, P_P0 = range(14)
N_PARAMS = 14
#: P_KIND values: how a quantity behaves above h_max.
KIND_FORCE, KIND_POWER = 0.0, 1.0


@njit(cache=True, inline="always")
def _weights(t: float) -> tuple[float, float, float, float, float, float, float, float]:
    """Uniform cubic B-spline weights and their t-derivatives at t in [0, 1]."""
    s = 1.0 - t
    t2 = t * t
    w0 = s * s * s / 6.0
    w1 = (3.0 * t2 * t - 6.0 * t2 + 4.0) / 6.0
    w2 = (-3.0 * t2 * t + 3.0 * t2 + 3.0 * t + 1.0) / 6.0
    w3 = t2 * t / 6.0
    d0 = -0.5 * s * s
    d1 = 1.5 * t2 - 2.0 * t
    d2 = -1.5 * t2 + t + 0.5
    d3 = 0.5 * t2
    return w0, w1, w2, w3, d0, d1, d2, d3


@njit(cache=True, inline="always")
def _locate(u: float, u0: float, du: float, n_nodes: int) -> tuple[int, float]:
    """Interval index and local coordinate of u (already inside the axis)."""
    s = (u - u0) / du
    i = int(s)
    if i < 0:
        i = 0
    elif i > n_nodes - 2:
        i = n_nodes - 2
    return i, s - i


@njit(cache=True, inline="always")
def _dot4(c: np.ndarray, i: int, j: int, k: int, w0: float, w1: float, w2: float, w3: float) -> float:
    return w0 * c[i, j, k] + w1 * c[i, j, k + 1] + w2 * c[i, j, k + 2] + w3 * c[i, j, k + 3]


@njit(cache=True)
def spline3(c: np.ndarray, par: np.ndarray, x: float, y: float, z: float) -> tuple[float, float, float, float]:
    """Spline value and its partial derivatives d/dx, d/dy, d/dz at a point inside the grid."""
    ix, tx = _locate(x, par[P_X0], par[P_DX], c.shape[0] - 2)
    iy, ty = _locate(y, par[P_Y0], par[P_DY], c.shape[1] - 2)
    iz, tz = _locate(z, par[P_Z0], par[P_DZ], c.shape[2] - 2)
    x0, x1, x2, x3, dx0, dx1, dx2, dx3 = _weights(tx)
    y0, y1, y2, y3, dy0, dy1, dy2, dy3 = _weights(ty)
    z0, z1, z2, z3, dz0, dz1, dz2, dz3 = _weights(tz)
    f = 0.0
    fx = 0.0
    fy = 0.0
    fz = 0.0
    for a in range(4):
        i = ix + a
        # Along z (value and slope) for the four y rows of this x plane.
        v0 = _dot4(c, i, iy, iz, z0, z1, z2, z3)
        v1 = _dot4(c, i, iy + 1, iz, z0, z1, z2, z3)
        v2 = _dot4(c, i, iy + 2, iz, z0, z1, z2, z3)
        v3 = _dot4(c, i, iy + 3, iz, z0, z1, z2, z3)
        s0 = _dot4(c, i, iy, iz, dz0, dz1, dz2, dz3)
        s1 = _dot4(c, i, iy + 1, iz, dz0, dz1, dz2, dz3)
        s2 = _dot4(c, i, iy + 2, iz, dz0, dz1, dz2, dz3)
        s3 = _dot4(c, i, iy + 3, iz, dz0, dz1, dz2, dz3)
        g = y0 * v0 + y1 * v1 + y2 * v2 + y3 * v3
        gy = dy0 * v0 + dy1 * v1 + dy2 * v2 + dy3 * v3
        gz = y0 * s0 + y1 * s1 + y2 * s2 + y3 * s3
        if a == 0:
            wa, da = x0, dx0
        elif a == 1:
            wa, da = x1, dx1
        elif a == 2:
            wa, da = x2, dx2
        else:
            wa, da = x3, dx3
        f += wa * g
        fx += da * g
        fy += wa * gy
        fz += wa * gz
    return f, fx / par[P_DX], fy / par[P_DY], fz / par[P_DZ]


@njit(cache=True)
def spline3_value(c: np.ndarray, par: np.ndarray, x: float, y: float, z: float) -> float:
    """Spline value at a point inside the grid (no derivatives: the RK4 stages' path)."""
    ix, tx = _locate(x, par[P_X0], par[P_DX], c.shape[0] - 2)
    iy, ty = _locate(y, par[P_Y0], par[P_DY], c.shape[1] - 2)
    iz, tz = _locate(z, par[P_Z0], par[P_DZ], c.shape[2] - 2)
    x0, x1, x2, x3, _, _, _, _ = _weights(tx)
    y0, y1, y2, y3, _, _, _, _ = _weights(ty)
    z0, z1, z2, z3, _, _, _, _ = _weights(tz)
    f = 0.0
    for a in range(4):
        i = ix + a
        g = (y0 * _dot4(c, i, iy, iz, z0, z1, z2, z3) + y1 * _dot4(c, i, iy + 1, iz, z0, z1, z2, z3)
             + y2 * _dot4(c, i, iy + 2, iz, z0, z1, z2, z3) + y3 * _dot4(c, i, iy + 3, iz, z0, z1, z2, z3))
        if a == 0:
            f += x0 * g
        elif a == 1:
            f += x1 * g
        elif a == 2:
            f += x2 * g
        else:
            f += x3 * g
    return f
