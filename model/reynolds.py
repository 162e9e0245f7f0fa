"""Finite-volume Reynolds equation (1) on one pad, and its projected SOR solver.

Grid: cell-centred in r (n_r cells between R_in and R_out) and theta (n_theta cells
over the pad, faces at the pad boundaries). Unknowns are cell-centre pressures.

Face fluxes come from two half-cells in series, each with its own gap and
viscosity: with q = -g_L (p_f - p_L) + c_L = -g_R (p_R - p_f) + c_R eliminated for
the face pressure p_f,

    q = -G (p_R - p_L) + (g_R c_L + g_L c_R) / (g_L + g_R),   G = g_L g_R / (g_L + g_R),

where g = F2 / (half-cell length) and c = omega r F1/F0 (Couette). Pressure is
linear inside each half-cell, so the scheme is exact for a gap step on a face (the
Rayleigh step) and conserves mass cell by cell.

Cavitation ``jfo`` (mass-conserving, Jakobsson-Floberg-Olsson / Elrod-Adams) solves
for pressure and film fraction together (:func:`jfo_sor`).

Cavitation ``reynolds`` is solved as the complementarity problem p >= p_cav,
A p - b >= 0, (p - p_cav)(A p - b) = 0 by projected SOR (Cryer), which converges to
its unique solution because A is a symmetric M-matrix. Sweeps are red-black ordered.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def assemble(
    f2: np.ndarray,
    ratio: np.ndarray,
    r: np.ndarray,
    dr: float,
    dth: float,
    omega: float,
    grooved: bool,
):
    """Face coefficients of the Reynolds equation on one pad.

    Args:
        f2: Dowson's F2 per cell, m^3/(Pa s), shape (n_r, n_theta).
        ratio: F1/F0 per cell, m.
        r: cell-centre radii, m.
        dr, dth: cell sizes, m and rad.
        omega: runner speed, rad/s.
        grooved: Dirichlet (groove) faces at the pad boundaries instead of periodic.

    Returns:
        gth (n_r, n_theta+1): theta-face conductances, m^3/(Pa s);
        cth (n_r, n_theta+1): theta-face Couette flux, m^3/s;
        gr (n_r+1, n_theta): r-face conductances, m^3/(Pa s) (faces 0 and n_r are the
        boundaries at R_in and R_out).
        Face j of theta lies between cells j-1 and j; with periodic pads face n_theta
        is face 0 again.
    """
    nr, nt = f2.shape
    gth = np.zeros((nr, nt + 1))
    cth = np.zeros((nr, nt + 1))
    gr = np.zeros((nr + 1, nt))
    half_t = 0.5 * dth
    half_r = 0.5 * dr
    for i in range(nr):
        ri = r[i]
        for j in range(nt + 1):
            if j == 0 or j == nt:
                if grooved:
                    # Dirichlet face: the half-cell of the only neighbouring cell.
                    c = j if j == 0 else nt - 1
                    g = f2[i, c] / (ri * half_t)
                    gth[i, j] = g * dr
                    cth[i, j] = omega * ri * ratio[i, c] * dr
                    continue
                left, right = nt - 1, 0
            else:
                left, right = j - 1, j
            gl = f2[i, left] / (ri * half_t)
            gg = f2[i, right] / (ri * half_t)
            cl = omega * ri * ratio[i, left]
            cg = omega * ri * ratio[i, right]
            s = gl + gg
            gth[i, j] = gl * gg / s * dr
            cth[i, j] = (gg * cl + gl * cg) / s * dr
    r_in = r[0] - half_r
    for j in range(nt):
        gr[0, j] = f2[0, j] / half_r * r_in * dth
        gr[nr, j] = f2[nr - 1, j] / half_r * (r[nr - 1] + half_r) * dth
        for i in range(1, nr):
            gs = f2[i - 1, j] / half_r
            gn = f2[i, j] / half_r
            gr[i, j] = gs * gn / (gs + gn) * (r_in + i * dr) * dth
    return gth, cth, gr


@njit(cache=True, nogil=True)
def _rhs(gth, cth, gr, area, hdot, p_in, p_out, grooved, p_groove):
    """Diagonal and right-hand side of the cell balances (Dirichlet parts folded in)."""
    nr, nt = area.shape
    diag = np.empty((nr, nt))
    b = np.empty((nr, nt))
    for i in range(nr):
        for j in range(nt):
            diag[i, j] = gth[i, j] + gth[i, j + 1] + gr[i, j] + gr[i + 1, j]
            bb = cth[i, j] - cth[i, j + 1] - hdot * area[i, j]
            if i == 0:
                bb += gr[0, j] * p_in
            if i == nr - 1:
                bb += gr[nr, j] * p_out
            if grooved:
                if j == 0:
                    bb += gth[i, 0] * p_groove
                if j == nt - 1:
                    bb += gth[i, nt] * p_groove
            b[i, j] = bb
    return diag, b


@njit(cache=True, nogil=True)
def psor(
    gth: np.ndarray,
    cth: np.ndarray,
    gr: np.ndarray,
    area: np.ndarray,
    hdot: float,
    p_in: float,
    p_out: float,
    grooved: bool,
    p_groove: float,
    cavitation: bool,
    p_cav: float,
    omega_sor: float,
    tol: float,
    max_sweeps: int,
    p: np.ndarray,
):
    """Solve the cell balances for pressure in place by (projected) SOR.

    Args:
        gth, cth, gr: face coefficients from :func:`assemble`.
        area: cell areas, m^2.
        hdot: squeeze velocity dh/dt, m/s.
        p_in, p_out: pressures at R_in (supply) and R_out (ambient), Pa.
        grooved, p_groove: groove pad boundaries and their pressure, Pa.
        cavitation: project onto p >= p_cav after each update (Reynolds condition).
        omega_sor: over-relaxation factor.
        tol: stop when the largest update is below tol times the pressure scale.
        max_sweeps: sweep limit.
        p: initial guess, overwritten with the solution, Pa.

    Returns:
        (sweeps, converged)
    """
    nr, nt = area.shape
    diag, b = _rhs(gth, cth, gr, area, hdot, p_in, p_out, grooved, p_groove)
    # Padded copy: ghost rows carry zero coefficients (Dirichlet folded into b), ghost
    # columns carry the periodic neighbours, so the inner loop has no branches.
    q = np.zeros((nr + 2, nt + 2))
    cw = np.empty((nr, nt))
    ce = np.empty((nr, nt))
    cs = np.empty((nr, nt))
    cn = np.empty((nr, nt))
    bb = np.empty((nr, nt))
    wrap = 0.0 if grooved else 1.0
    floor = p_cav if cavitation else -np.inf
    scale = max(abs(p_in), abs(p_out), abs(p_groove), 1.0)
    for i in range(nr):
        for j in range(nt):
            inv = omega_sor / diag[i, j]
            cw[i, j] = gth[i, j] * inv * (wrap if j == 0 else 1.0)
            ce[i, j] = gth[i, j + 1] * inv * (wrap if j == nt - 1 else 1.0)
            cs[i, j] = gr[i, j] * inv if i > 0 else 0.0
            cn[i, j] = gr[i + 1, j] * inv if i < nr - 1 else 0.0
            bb[i, j] = b[i, j] * inv
            v = max(p[i, j], floor)
            q[i + 1, j + 1] = v
            scale = max(scale, abs(v))
    keep = 1.0 - omega_sor
    sweeps = 0
    converged = False
    while sweeps < max_sweeps:
        sweeps += 1
        dmax = 0.0
        pmax = 0.0
        # Red-black ordering: within a colour no cell reads another of its colour, so
        # updates carry no dependency chain (faster than lexicographic, same rate).
        for colour in range(2):
            for i in range(nr):
                row = q[i + 1]
                up = q[i]
                dn = q[i + 2]
                row[0] = row[nt]
                row[nt + 1] = row[1]
                for j in range((i + colour) % 2, nt, 2):
                    old = row[j + 1]
                    new = (
                        keep * old
                        + bb[i, j]
                        + cw[i, j] * row[j]
                        + ce[i, j] * row[j + 2]
                        + cs[i, j] * up[j + 1]
                        + cn[i, j] * dn[j + 1]
                    )
                    new = max(new, floor)
                    row[j + 1] = new
                    dmax = max(dmax, abs(new - old))
                    pmax = max(pmax, abs(new))
        scale = max(scale, pmax)
        if dmax <= tol * scale:
            converged = True
            break
    for i in range(nr):
        for j in range(nt):
            p[i, j] = q[i + 1, j + 1]
    return sweeps, converged


@njit(cache=True, nogil=True)
def face_fluxes(gth, cth, gr, p, p_in, p_out, grooved, p_groove, theta):
    """Volume fluxes of liquid through every face, m^3/s (+theta and +r positive).

    The Couette part carries the upwind cell's film fraction ``theta`` (all ones for
    full-film and Reynolds cavitation; grooves are flooded).
    """
    nr, nt = p.shape
    qth = np.empty((nr, nt + 1))
    qr = np.empty((nr + 1, nt))
    for i in range(nr):
        for j in range(nt + 1):
            if j == 0:
                left = p_groove if grooved else p[i, nt - 1]
                right = p[i, 0]
                tl = 1.0 if grooved else theta[i, nt - 1]
                tr = theta[i, 0]
            elif j == nt:
                left = p[i, nt - 1]
                right = p_groove if grooved else p[i, 0]
                tl = theta[i, nt - 1]
                tr = 1.0 if grooved else theta[i, 0]
            else:
                left = p[i, j - 1]
                right = p[i, j]
                tl = theta[i, j - 1]
                tr = theta[i, j]
            c = cth[i, j]
            qth[i, j] = -gth[i, j] * (right - left) + c * (tl if c >= 0.0 else tr)
    for j in range(nt):
        qr[0, j] = -gr[0, j] * (p[0, j] - p_in)
        qr[nr, j] = -gr[nr, j] * (p_out - p[nr - 1, j])
        for i in range(1, nr):
            qr[i, j] = -gr[i, j] * (p[i, j] - p[i - 1, j])
    return qth, qr


@njit(cache=True, nogil=True)
def pressure_gradients(f2, ratio, r, dr, dth, omega, p, qth, qr):
    """Cell-centre pressure gradients (dp/dr, dp/(r dtheta)), Pa/m, from face pressures.

    Face pressures come from each cell's own half-cell flux law, so the gradient is
    one-sided on each side of a gap step and consistent with the fluxes.
    """
    nr, nt = p.shape
    dpr = np.empty((nr, nt))
    dpt = np.empty((nr, nt))
    half_r = 0.5 * dr
    for i in range(nr):
        ri = r[i]
        for j in range(nt):
            g = f2[i, j] / (ri * 0.5 * dth)
            c = omega * ri * ratio[i, j]
            # q = -g (p_f - p_P) + c on the east half, q = -g (p_P - p_f) + c on the west.
            pe = p[i, j] + (c - qth[i, j + 1] / dr) / g
            pw = p[i, j] - (c - qth[i, j] / dr) / g
            dpt[i, j] = (pe - pw) / (ri * dth)
            gg = f2[i, j] / half_r
            rn = ri + half_r
            rs = ri - half_r
            pn = p[i, j] - qr[i + 1, j] / (rn * dth) / gg
            ps = p[i, j] + qr[i, j] / (rs * dth) / gg
            dpr[i, j] = (pn - ps) / dr
    return dpr, dpt


def optimal_omega(r: np.ndarray, dr: float, dth: float, n_r: int, n_theta: int, grooved: bool) -> float:
    """SOR factor from the Jacobi spectral radius of the model Laplacian on this grid."""
    rm = float(np.mean(r))
    ar = 1.0 / dr**2
    at = 1.0 / (rm * dth) ** 2
    ct = math.cos(math.pi / n_theta) if grooved else 1.0
    rho = (ar * math.cos(math.pi / n_r) + at * ct) / (ar + at)
    return 2.0 / (1.0 + math.sqrt(max(1.0 - rho * rho, 1e-12)))


@njit(cache=True, nogil=True)
def jfo_sor(
    gth: np.ndarray,
    cth: np.ndarray,
    gr: np.ndarray,
    area: np.ndarray,
    hdot: float,
    p_in: float,
    p_out: float,
    grooved: bool,
    p_groove: float,
    p_cav: float,
    omega_sor: float,
    tol: float,
    max_sweeps: int,
    p: np.ndarray,
    theta: np.ndarray,
):
    """Mass-conserving (JFO / Elrod-Adams) cavitation by a switching Gauss-Seidel.

    Unknowns: pressure p and film fraction theta (liquid share of the gap) with
    p >= p_cav, theta <= 1 and (p - p_cav)(1 - theta) = 0. The Couette flux through a
    theta-face carries the upwind cell's film fraction, so the ruptured film is
    transported and mass is conserved through rupture and reformation. Per cell (the
    scheme of Ausas et al. 2009): update p as if full; if it falls below p_cav, hold
    p = p_cav and solve the cell's balance for theta instead (clamped to [0, 1]).
    Sweeps run lexicographically in +theta, the direction of the Couette transport.

    ``p`` and ``theta`` are initial guesses, overwritten. Returns (sweeps, converged).
    """
    nr, nt = area.shape
    diag, b0 = _rhs(gth, cth, gr, area, 0.0, p_in, p_out, grooved, p_groove)
    scale = max(abs(p_in), abs(p_out), abs(p_groove), 1.0)
    for i in range(nr):
        for j in range(nt):
            if p[i, j] < p_cav:
                p[i, j] = p_cav
            scale = max(scale, abs(p[i, j]))
    sweeps = 0
    converged = False
    while sweeps < max_sweeps:
        sweeps += 1
        dmax = 0.0
        tmax = 0.0
        pmax = 0.0
        for i in range(nr):
            for j in range(nt):
                jw = j - 1 if j > 0 else nt - 1
                je = j + 1 if j < nt - 1 else 0
                # Pressure couplings (Dirichlet parts are in b0 through _rhs).
                s = 0.0
                if j > 0 or not grooved:
                    s += gth[i, j] * p[i, jw]
                if j < nt - 1 or not grooved:
                    s += gth[i, j + 1] * p[i, je]
                if i > 0:
                    s += gr[i, j] * p[i - 1, j]
                if i < nr - 1:
                    s += gr[i + 1, j] * p[i + 1, j]
                # _rhs folded the full-film Couette balance cth_w - cth_e into b0: undo it
                # and apply the film fractions (grooves are flooded: theta = 1 there).
                s += b0[i, j] - (cth[i, j] - cth[i, j + 1])
                cw = cth[i, j]
                ce = cth[i, j + 1]
                th_w = theta[i, jw] if (j > 0 or not grooved) else 1.0
                th_e = theta[i, je] if (j < nt - 1 or not grooved) else 1.0
                inflow = 0.0   # Couette liquid entering from neighbours
                out_coef = 0.0  # Couette liquid leaving, per unit theta_P
                if cw >= 0.0:
                    inflow += cw * th_w
                else:
                    out_coef -= cw
                if ce >= 0.0:
                    out_coef += ce
                else:
                    inflow -= ce * th_e
                out_coef += hdot * area[i, j]
                old_p = p[i, j]
                old_t = theta[i, j]
                # Full film: theta_P = 1.
                p_full = (s + inflow - out_coef) / diag[i, j]
                new_p = old_p + omega_sor * (p_full - old_p)
                if new_p > p_cav:
                    p[i, j] = new_p
                    theta[i, j] = 1.0
                else:
                    p[i, j] = p_cav
                    if out_coef > 0.0:
                        t = (s + inflow - diag[i, j] * p_cav) / out_coef
                        theta[i, j] = min(1.0, max(0.0, t))
                    else:
                        theta[i, j] = 1.0  # a closing, still film cannot rupture
                dmax = max(dmax, abs(p[i, j] - old_p))
                tmax = max(tmax, abs(theta[i, j] - old_t))
                pmax = max(pmax, abs(p[i, j]))
        scale = max(scale, pmax)
        if dmax <= tol * scale and tmax <= tol:
            converged = True
            break
    return sweeps, converged
