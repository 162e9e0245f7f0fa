"""Lubricant properties: the viscosity law and Dowson's functions."""
from __future__ import annotations

import numpy as np


def viscosity(temperature_C: np.ndarray | float, mu0_Pa_s: float, lam_per_K: float, ts_C: float) -> np.ndarray:
    """mu = mu0 exp(-lambda (T - Ts)), Pa s."""
    return mu0_Pa_s * np.exp(-lam_per_K * (np.asarray(temperature_C) - ts_C))


def dowson_functions(h: np.ndarray, mu_nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dowson's functions F0, F1, F2 across the film by Gauss-Legendre quadrature.

    ``mu_nodes[..., k]`` is the viscosity at the quadrature abscissa ``y_k = h (1 + x_k) / 2``
    of :func:`film_nodes`; y = 0 is the runner. For a viscosity uniform across the
    film (the paper's 2-D energy equation) they are h/mu, h^2/(2 mu), h^3/(12 mu),
    which :func:`dowson_uniform` gives directly.

    Returns F0 (m/(Pa s)), F1 (m^2/(Pa s)), F2 (m^3/(Pa s)).
    """
    x, w = np.polynomial.legendre.leggauss(mu_nodes.shape[-1])
    y = 0.5 * h[..., None] * (1.0 + x)
    wy = 0.5 * h[..., None] * w
    inv = wy / mu_nodes
    f0 = inv.sum(-1)
    f1 = (inv * y).sum(-1)
    f2 = (inv * y * (y - (f1 / f0)[..., None])).sum(-1)
    return f0, f1, f2


def film_nodes(n: int) -> np.ndarray:
    """Quadrature abscissae across the film as fractions y/h (0 runner, 1 pad)."""
    x, _ = np.polynomial.legendre.leggauss(n)
    return 0.5 * (1.0 + x)


def dowson_uniform(h: np.ndarray, mu: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Dowson's functions for a viscosity uniform across the film: h/mu, h^2/(2mu), h^3/(12mu)."""
    return h / mu, h * h / (2.0 * mu), h**3 / (12.0 * mu)
