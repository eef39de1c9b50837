"""Smooth switching function h of Definition 1 and its two uses (D3)."""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def h_tilde(x_norm, a, b, n):
    """Definition 1: 0 for |x| <= a, 1 for |x| >= b, C^n in between (argument is |x|)."""
    if x_norm <= a:
        return 0.0
    if x_norm >= b:
        return 1.0
    s = (x_norm * x_norm - a * a) / (b * b - a * a)
    return 1.0 - np.cos(0.5 * np.pi * np.sin(0.5 * np.pi * s) ** n) ** n


@njit(cache=True)
def h_region(r_norm, v_norm, sigma_norm, omega_norm, nu_abs, bounds, n):
    """h = 1 - prod_g (1 - h~(inner_g, outer_g, n)) over the five groups of §5.

    ``bounds`` (2, 5): inner (Omega_n2) and outer (Omega_n1) bounds of
    |r|, |v|, |sigma|, |omega|, |nu|. h = 0 inside Omega_n2, 1 outside Omega_n1.
    """
    vals = (r_norm, v_norm, sigma_norm, omega_norm, nu_abs)
    p = 1.0
    for g in range(5):
        p *= 1.0 - h_tilde(vals[g], bounds[0, g], bounds[1, g], n)
    return 1.0 - p


def wrap_angle(x: float) -> float:
    """Wrap to (-pi, pi]."""
    return float(np.pi - (np.pi - x) % (2.0 * np.pi))
