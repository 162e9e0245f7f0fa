"""All squeeze-velocity nodes of one (h, p_s) of the film table in one pass.

At a table node (h, p_s) the film table needs the force and the friction power loss
at every squeeze velocity hdot_k with the viscosity field frozen at the THD solution
at rest. With the viscosity frozen, the Reynolds equation's coefficients (the face
conductances and Couette fluxes of :func:`model.reynolds.assemble`) do not depend
on hdot: hdot enters only the right-hand side, as ``-hdot * area``. So the m solves
share one assembled operator, and :func:`psor_batch` runs them together: the same
red-black projected SOR as :func:`model.reynolds.psor`, with the m right-hand sides
on the innermost axis, where the compiler vectorises the update over them (the
coefficients are loaded once per cell for all m). Each right-hand side keeps its
own convergence test and stops changing once it has met it, so its result is what
:func:`model.reynolds.psor` gives from the same start (to round-off).

Only the full-film and Reynolds cavitation conditions take this path; the
mass-conserving JFO model (a switching Gauss-Seidel in the direction of the
Couette flow) is solved node by node by :func:`model.film.solve`.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from model.reynolds import _rhs, assemble


#: The float32 phase stops at this relative update, or after SINGLE_MAX_SWEEPS (its rounding,
#: amplified by over-relaxation, sets a floor near 1e-6).
SINGLE_TOL = 1e-5
SINGLE_MAX_SWEEPS = 400
#: Sweeps between convergence tests.
CHECK_EVERY = 4


@njit(cache=True, nogil=True)
def _sweeps(q, cw, ce, cs, cn, bb, ar, hdot, w, floor, tol, scale, sweeps, converged, n, max_sweeps, quota, dmax,
            pmax):
    """Red-black projected SOR sweeps over a batch (right-hand sides on the last axis of
    the padded ``q``) until ``quota`` more of them have met ``update <= tol * scale``,
    all have, or ``max_sweeps`` is reached; returns the sweep count ``n`` reached.

    The test is made every :data:`CHECK_EVERY` sweeps (tracking the largest update and
    pressure per right-hand side costs as much as the update itself), so a right-hand
    side may sweep up to ``CHECK_EVERY - 1`` times past the sweep that met it. ``w`` is
    each right-hand side's relaxation factor, set to 0 once it converges (it then stops
    changing); works in the dtype of ``q`` (float32 or float64). ``dmax``, ``pmax``: work
    space of the batch's size in that dtype (allocated by the caller: an allocation here
    compiles numba's ``np.zeros`` once per precision, 0.13 s on a first build).
    """
    nr, nt = cw.shape
    m = hdot.size
    left = 0
    for k in range(m):
        left += not converged[k]
    target = max(left - quota, 0)
    while n < max_sweeps and left > target:
        n += 1
        check = n % CHECK_EVERY == 0 or n == max_sweeps
        dmax[:] = 0
        pmax[:] = 0
        for colour in range(2):
            for i in range(nr):
                row = q[i + 1]
                up = q[i]
                dn = q[i + 2]
                for k in range(m):
                    row[0, k] = row[nt, k]
                    row[nt + 1, k] = row[1, k]
                for j in range((i + colour) % 2, nt, 2):
                    a_w = cw[i, j]
                    a_e = ce[i, j]
                    a_s = cs[i, j]
                    a_n = cn[i, j]
                    b0 = bb[i, j]
                    a_r = ar[i, j]
                    west = row[j]
                    east = row[j + 2]
                    cell = row[j + 1]
                    south = up[j + 1]
                    north = dn[j + 1]
                    if check:
                        for k in range(m):  # vectorised over the right-hand sides
                            old = cell[k]
                            gs = (b0 - hdot[k] * a_r + a_w * west[k] + a_e * east[k] + a_s * south[k]
                                  + a_n * north[k])
                            new = max(old + w[k] * (gs - old), floor)
                            cell[k] = new
                            dmax[k] = max(dmax[k], abs(new - old))
                            pmax[k] = max(pmax[k], abs(new))
                    else:
                        for k in range(m):
                            old = cell[k]
                            gs = (b0 - hdot[k] * a_r + a_w * west[k] + a_e * east[k] + a_s * south[k]
                                  + a_n * north[k])
                            cell[k] = max(old + w[k] * (gs - old), floor)
        if not check:
            continue
        for k in range(m):
            if converged[k]:
                continue
            scale[k] = max(scale[k], pmax[k])
            if dmax[k] <= tol * scale[k]:
                converged[k] = True
                sweeps[k] = n
                w[k] = 0
                left -= 1
    return n


def _solve(q, cw, ce, cs, cn, bb, ar, hdot, omega_sor, floor, tol, scale, max_sweeps, out, sweeps_out,
           converged_out):
    """:func:`_sweeps` to convergence, dropping converged right-hand sides from the batch
    as they accumulate (a copy of the batch costs about one sweep). Results go to
    ``out[k]`` (padded layout stripped), their sweep counts and flags to ``sweeps_out``,
    ``converged_out``. In Python: a compiled caller would compile :func:`_sweeps` again into
    itself; these are a few calls per batch."""
    nr, nt = cw.shape
    floor = q.dtype.type(floor)
    cols = np.arange(hdot.size)
    n = 0
    while True:
        m = hdot.size
        w = np.full(m, omega_sor, q.dtype)
        sweeps = np.full(m, max_sweeps, np.int64)
        converged = np.zeros(m, dtype=np.bool_)
        n = _sweeps(q, cw, ce, cs, cn, bb, ar, hdot, w, floor, tol, scale, sweeps, converged, n, max_sweeps,
                    max(1, m // 8), np.zeros(m, q.dtype), np.zeros(m, q.dtype))
        done = converged | (n >= max_sweeps)
        c = cols[done]
        out[c] = q[1:nr + 1, 1:nt + 1, done].transpose(2, 0, 1)
        sweeps_out[c] = sweeps[done]
        converged_out[c] = converged[done]
        if done.all():
            return
        keep = ~done
        q, hdot, scale, cols = np.ascontiguousarray(q[:, :, keep]), hdot[keep], scale[keep], cols[keep]


@njit(cache=True, nogil=True)
def _operator(gth, cth, gr, area, p_in, p_out, grooved, p_groove, floor, p, q, coef, scale):
    """The batch's scaled coefficients and padded start: ``coef`` (6, n_r, n_theta) gets
    the west, east, south, north, constant and squeeze coefficients over the diagonal,
    ``q`` the start ``p`` (m, n_r, n_theta) above ``floor`` with the right-hand sides
    innermost, ``scale`` the pressure scale of each."""
    nr, nt = area.shape
    m = p.shape[0]
    diag, b = _rhs(gth, cth, gr, area, 0.0, p_in, p_out, grooved, p_groove)
    wrap = 0.0 if grooved else 1.0
    for i in range(nr):
        for j in range(nt):
            inv = 1.0 / diag[i, j]
            coef[0, i, j] = gth[i, j] * inv * (wrap if j == 0 else 1.0)
            coef[1, i, j] = gth[i, j + 1] * inv * (wrap if j == nt - 1 else 1.0)
            coef[2, i, j] = gr[i, j] * inv if i > 0 else 0.0
            coef[3, i, j] = gr[i + 1, j] * inv if i < nr - 1 else 0.0
            coef[4, i, j] = b[i, j] * inv
            coef[5, i, j] = area[i, j] * inv
            for k in range(m):
                v = max(p[k, i, j], floor)
                q[i + 1, j + 1, k] = v
                scale[k] = max(scale[k], abs(v))


def psor_batch(
    gth: np.ndarray,
    cth: np.ndarray,
    gr: np.ndarray,
    area: np.ndarray,
    hdot: np.ndarray,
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
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`model.reynolds.psor` for m squeeze velocities at once, in place.

    Two phases: sweeps in float32 (twice the SIMD lanes and half the memory traffic of
    float64) until the update is below :data:`SINGLE_TOL`, then in float64 from there
    to the test of :func:`model.reynolds.psor`; so the result meets the same test as a
    float64 solve (its rounding is float64's), and the float32 phase only warm-starts it.

    The phases are separate compiled kernels composed here: a compiled caller would
    compile its callees again into itself (numba links and optimises them together),
    which took its compile from 2.5 s to 11 s; the Python between them is a few
    calls per table node.

    Args:
        gth, cth, gr: face coefficients from :func:`model.reynolds.assemble`.
        area: cell areas, m^2, shape (n_r, n_theta).
        hdot: squeeze velocities, m/s, shape (m,).
        p_in, p_out, grooved, p_groove, cavitation, p_cav, omega_sor, tol, max_sweeps:
            as for :func:`model.reynolds.psor` (pressures in Pa).
        p: initial guesses, shape (m, n_r, n_theta), Pa; overwritten with the solutions.

    Returns:
        (sweeps, converged) per right-hand side, shape (m,): the sweeps of both phases
        to its convergence (``max_sweeps`` if the float64 phase never met its test).
    """
    nr, nt = area.shape
    m = hdot.size
    floor = float(p_cav) if cavitation else -np.inf
    # Padded, right-hand sides innermost: ghost rows carry zero coefficients (Dirichlet
    # folded into b), ghost columns the periodic neighbours (refreshed every half sweep).
    q = np.zeros((nr + 2, nt + 2, m))
    coef = np.empty((6, nr, nt))
    scale = np.full(m, max(abs(p_in), abs(p_out), abs(p_groove), 1.0))
    _operator(gth, cth, gr, area, float(p_in), float(p_out), bool(grooved), float(p_groove), floor, p, q, coef,
              scale)
    hdot = np.ascontiguousarray(hdot, dtype=np.float64)
    first = np.zeros(m, np.int64)
    ok = np.zeros(m, dtype=np.bool_)
    if tol < SINGLE_TOL:
        c32 = coef.astype(np.float32)
        _solve(q.astype(np.float32), c32[0], c32[1], c32[2], c32[3], c32[4], c32[5], hdot.astype(np.float32),
               float(omega_sor), floor, SINGLE_TOL, scale.copy(), min(int(max_sweeps), SINGLE_MAX_SWEEPS), p, first, ok)
        q[1:nr + 1, 1:nt + 1, :] = np.maximum(p.transpose(1, 2, 0), floor)
    sweeps = np.zeros(m, np.int64)
    converged = np.zeros(m, dtype=np.bool_)
    _solve(q, coef[0], coef[1], coef[2], coef[3], coef[4], coef[5], hdot, float(omega_sor), floor, float(tol), scale,
           int(max_sweeps), p, sweeps, converged)
    return sweeps + first, converged


@njit(cache=True, nogil=True)
def friction_torque(
    p: np.ndarray,
    gth: np.ndarray,
    cth: np.ndarray,
    f0: np.ndarray,
    f1: np.ndarray,
    f2: np.ndarray,
    r: np.ndarray,
    dth: float,
    dr: float,
    omega: float,
    grooved: bool,
    p_groove: float,
    pads: int,
) -> float:
    """Friction torque on the runner of a full (unruptured) film, N m.

    What :func:`model.film.solve` computes from :func:`model.reynolds.face_fluxes` and
    :func:`model.reynolds.pressure_gradients` with film fraction 1:
    ``pads * sum (omega r / F0 + (F1/F0) dp/(r dtheta)) r A`` with the theta-gradient
    from the face pressures of each cell's own half-cell flux law.
    """
    nr, nt = p.shape
    total = 0.0
    for i in range(nr):
        ri = r[i]
        for j in range(nt):
            # theta-face fluxes of this cell (west face j, east face j + 1).
            if j == 0:
                left = p_groove if grooved else p[i, nt - 1]
            else:
                left = p[i, j - 1]
            if j == nt - 1:
                right = p_groove if grooved else p[i, 0]
            else:
                right = p[i, j + 1]
            q_w = -gth[i, j] * (p[i, j] - left) + cth[i, j]
            q_e = -gth[i, j + 1] * (right - p[i, j]) + cth[i, j + 1]
            ratio = f1[i, j] / f0[i, j]
            g = f2[i, j] / (ri * 0.5 * dth)
            c = omega * ri * ratio
            pe = p[i, j] + (c - q_e / dr) / g
            pw = p[i, j] - (c - q_w / dr) / g
            dpt = (pe - pw) / (ri * dth)
            tau = omega * ri / f0[i, j] + ratio * dpt
            total += tau * ri * (ri * dr * dth)
    return pads * total


def squeeze_nodes(
    gap: np.ndarray,
    mu: np.ndarray,
    r: np.ndarray,
    dr: float,
    dth: float,
    area: np.ndarray,
    omega: float,
    grooved: bool,
    hdot: np.ndarray,
    p_s: float,
    p_a: float,
    p_groove: float,
    cavitation: bool,
    p_cav: float,
    omega_sor: float,
    tol: float,
    max_sweeps: int,
    p_start: np.ndarray,
    pads: int,
    chamber_area: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Total axial force and power loss at each squeeze velocity, viscosity frozen.

    Args:
        gap: film gap h at cell centres, m; mu: the frozen viscosity field, Pa s.
        r, dr, dth, area: the pad's grid (:class:`model.problem.Problem`).
        omega: runner speed, rad/s. hdot: squeeze velocities, m/s, shape (m,).
        p_s, p_a, p_groove: supply, ambient and groove pressures, gauge, Pa.
        cavitation, p_cav: the Reynolds condition p >= p_cav (Pa), or a full film.
        omega_sor, tol, max_sweeps: the SOR controls of :func:`model.reynolds.psor`.
        p_start: the initial guess of every solve (the film at rest), Pa.
        pads: number of pads; chamber_area: pi R_in^2, m^2.

    Returns:
        force (N, pads + chamber), power loss (W), sweeps, converged; each shape (m,).
    """
    f0 = gap / mu
    f1 = gap * gap / (2.0 * mu)
    f2 = gap * gap * gap / (12.0 * mu)
    gth, cth, gr = assemble(f2, f1 / f0, r, dr, dth, omega, grooved)
    m = hdot.size
    p = np.empty((m,) + gap.shape)
    p[:] = p_start
    sweeps, converged = psor_batch(gth, cth, gr, area, hdot, p_s, p_a, grooved, p_groove, cavitation, p_cav,
                                   omega_sor, tol, max_sweeps, p)
    force = np.empty(m)
    power = np.empty(m)
    _forces(p, area, gth, cth, f0, f1, f2, r, dth, dr, omega, grooved, p_groove, pads, chamber_area * p_s, force, power)
    return force, power, sweeps, converged


@njit(cache=True, nogil=True)
def _forces(p, area, gth, cth, f0, f1, f2, r, dth, dr, omega, grooved, p_groove, pads, chamber, force, power):
    """Total axial force (pads + ``chamber``, N) and power loss (W) of each solution ``p[k]``."""
    m, nr, nt = p.shape
    for k in range(m):
        load = 0.0
        for i in range(nr):
            for j in range(nt):
                load += p[k, i, j] * area[i, j]
        force[k] = pads * load + chamber
        power[k] = omega * friction_torque(p[k], gth, cth, f0, f1, f2, r, dth, dr, omega, grooved, p_groove, pads)
