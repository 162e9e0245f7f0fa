"""Energy equation (2): upwind finite volumes on the Reynolds solution's face fluxes.

Equation (2) is advective: rho c_p (u . grad T) = Phi, with the film-mean velocities
and the viscous dissipation Phi per unit volume. Integrated over a cell with the
mass-conserving face fluxes F of the Reynolds solution it reads

    sum over inflow faces  F (T_P - T_upstream) = Phi h A / (rho c_p).

Upstream temperatures: the neighbouring cell; the supply temperature Ts where fluid
enters from the chamber at R_in or is drawn in from the ambient at R_out; across a pad
boundary, Ts + carry_over (T_neighbour - Ts) (the mixing assumption: the fraction
1 - carry_over of the temperature rise is lost to supply-temperature fluid in the
taper's pocket or in the groove). Fluid that the flux field creates inside a cell
(squeezed out of a closing gap, or the ruptured film of a cavitated zone) enters at
Ts. With carry_over < 1 every upwind chain ends at a boundary or a pad boundary, so
the system is a nonsingular M-matrix at every operating point, even where streamlines
close around the ring.

Solved by line Gauss-Seidel: each ring (fixed r) is a cyclic tridiagonal system in
theta, solved exactly; rings are swept alternately outward and inward.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _cyclic_tridiag(a, b, c, d, x, bb, u, z, cp, dp):
    """Solve a_j x_{j-1} + b_j x_j + c_j x_{j+1} = d_j with periodic wrap (Sherman-Morrison)."""
    n = b.shape[0]
    gamma = -b[0]
    for j in range(n):
        bb[j] = b[j]
        u[j] = 0.0
    bb[0] = b[0] - gamma
    bb[n - 1] = b[n - 1] - a[0] * c[n - 1] / gamma
    u[0] = gamma
    u[n - 1] = c[n - 1]
    # Thomas on the modified tridiagonal for two right-hand sides (d and u).
    cp[0] = c[0] / bb[0]
    dp[0] = d[0] / bb[0]
    z[0] = u[0] / bb[0]
    for j in range(1, n):
        m = bb[j] - a[j] * cp[j - 1]
        cp[j] = c[j] / m
        dp[j] = (d[j] - a[j] * dp[j - 1]) / m
        z[j] = (u[j] - a[j] * z[j - 1]) / m
    for j in range(n - 2, -1, -1):
        dp[j] -= cp[j] * dp[j + 1]
        z[j] -= cp[j] * z[j + 1]
    fact = (dp[0] + a[0] * dp[n - 1] / gamma) / (1.0 + z[0] + a[0] * z[n - 1] / gamma)
    for j in range(n):
        x[j] = dp[j] - fact * z[j]


@njit(cache=True, nogil=True)
def solve_energy(
    qth: np.ndarray,
    qr: np.ndarray,
    heat: np.ndarray,
    rho_c: float,
    ts: float,
    carry_over: float,
    tol: float,
    max_sweeps: int,
    t: np.ndarray,
):
    """Temperature field, deg C, solved in place in ``t``.

    Args:
        qth: theta-face volume fluxes (n_r, n_theta+1), m^3/s.
        qr: r-face volume fluxes (n_r+1, n_theta), m^3/s.
        heat: dissipated power per cell, W.
        rho_c: volumetric heat capacity, J/(m^3 K).
        ts: supply temperature, deg C.
        carry_over: fraction of the temperature rise carried across a pad boundary.
        tol: stop when the largest change in a sweep is below tol, K.
        max_sweeps: sweep limit (outward + inward counts as two).
        t: initial guess, overwritten.

    Returns:
        (sweeps, converged)
    """
    nr, nt = heat.shape
    diag = np.empty((nr, nt))
    aw = np.zeros((nr, nt))
    ae = np.zeros((nr, nt))
    a_s = np.zeros((nr, nt))
    an = np.zeros((nr, nt))
    rhs = np.empty((nr, nt))
    for i in range(nr):
        for j in range(nt):
            qw = qth[i, j]
            qe = qth[i, j + 1]
            qs = qr[i, j]
            qn = qr[i + 1, j]
            s_in = 0.0
            s_out = 0.0
            rr = heat[i, j] / rho_c
            if qw > 0.0:
                s_in += qw
                if j == 0:
                    aw[i, j] = carry_over * qw
                    rr += (1.0 - carry_over) * qw * ts
                else:
                    aw[i, j] = qw
            else:
                s_out -= qw
            if qe < 0.0:
                s_in -= qe
                if j == nt - 1:
                    ae[i, j] = -carry_over * qe
                    rr -= (1.0 - carry_over) * qe * ts
                else:
                    ae[i, j] = -qe
            else:
                s_out += qe
            if qs > 0.0:
                s_in += qs
                if i == 0:
                    rr += qs * ts
                else:
                    a_s[i, j] = qs
            else:
                s_out -= qs
            if qn < 0.0:
                s_in -= qn
                if i == nr - 1:
                    rr -= qn * ts
                else:
                    an[i, j] = -qn
            else:
                s_out += qn
            surplus = s_out - s_in
            if surplus > 0.0:
                rr += surplus * ts
                s_in += surplus
            if s_in <= 0.0:
                # No flow at all through the cell: nothing carries heat, keep Ts.
                s_in = 1.0
                rr = ts
                aw[i, j] = 0.0
                ae[i, j] = 0.0
                a_s[i, j] = 0.0
                an[i, j] = 0.0
            diag[i, j] = s_in
            rhs[i, j] = rr
    a = np.empty(nt)
    b = np.empty(nt)
    c = np.empty(nt)
    d = np.empty(nt)
    x = np.empty(nt)
    w1 = np.empty(nt)
    w2 = np.empty(nt)
    w3 = np.empty(nt)
    w4 = np.empty(nt)
    w5 = np.empty(nt)
    sweeps = 0
    converged = False
    while sweeps < max_sweeps:
        dmax = 0.0
        for half in range(2):
            sweeps += 1
            for k in range(nr):
                i = k if half == 0 else nr - 1 - k
                for j in range(nt):
                    a[j] = -aw[i, j]
                    b[j] = diag[i, j]
                    c[j] = -ae[i, j]
                    dd = rhs[i, j]
                    if i > 0:
                        dd += a_s[i, j] * t[i - 1, j]
                    if i < nr - 1:
                        dd += an[i, j] * t[i + 1, j]
                    d[j] = dd
                _cyclic_tridiag(a, b, c, d, x, w1, w2, w3, w4, w5)
                for j in range(nt):
                    ch = abs(x[j] - t[i, j])
                    if ch > dmax:
                        dmax = ch
                    t[i, j] = x[j]
        if dmax <= tol:
            converged = True
            break
    return sweeps, converged


@njit(cache=True, nogil=True)
def dissipation(h, mu, r, omega, dpr, dpt, area, theta):
    """Viscous dissipation per cell, W: (h^2/(12 mu)) |grad p|^2 + theta mu (omega r / h)^2, times h A.

    ``theta`` is the film fraction (1 in a full film): a ruptured film shears only its
    liquid share.
    """
    nr, nt = h.shape
    q = np.empty((nr, nt))
    for i in range(nr):
        u = omega * r[i]
        for j in range(nt):
            hh = h[i, j]
            m = mu[i, j]
            phi = hh * hh / (12.0 * m) * (dpr[i, j] ** 2 + dpt[i, j] ** 2) + theta[i, j] * m * (u / hh) ** 2
            q[i, j] = phi * hh * area[i, j]
    return q
