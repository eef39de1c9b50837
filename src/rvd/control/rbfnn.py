"""Gaussian radial-basis-function network of §2.2: phi_i(y) = exp(-|y - mu_i|^2 / eta_i^2)."""
from __future__ import annotations

import numpy as np
from numba import njit
from scipy.spatial import cKDTree


def sphere_centres(nodes: int, dim: int, radius: float, seed: int) -> np.ndarray:
    """``nodes`` centres uniform on the sphere |y| = radius in R^dim (D4), seeded."""
    g = np.random.default_rng(seed).standard_normal((nodes, dim))
    return radius * g / np.linalg.norm(g, axis=1, keepdims=True)


def median_nn_distance(centres: np.ndarray) -> float:
    """Median distance from each centre to its nearest neighbour."""
    d, _ = cKDTree(centres).query(centres, k=2)
    return float(np.median(d[:, 1]))


@njit(cache=True)
def rbf_phi_into(y, centres, inv_eta2, phi):
    """Phi(y) into phi (l,) for centres (l, m) and 1/eta_i^2 (l,)."""
    l, m = centres.shape
    for i in range(l):
        s = 0.0
        for j in range(m):
            dj = y[j] - centres[i, j]
            s += dj * dj
        phi[i] = np.exp(-s * inv_eta2[i])


@njit(cache=True)
def rbf_phi(y, centres, inv_eta2):
    """Phi(y) (l,) for centres (l, m) and 1/eta_i^2 (l,)."""
    phi = np.empty(centres.shape[0])
    rbf_phi_into(y, centres, inv_eta2, phi)
    return phi


class RBFNetwork:
    """Centres and spreads of the network; ``phi(y)`` evaluates the basis."""

    def __init__(self, centres: np.ndarray, spreads: np.ndarray):
        self.centres = np.ascontiguousarray(centres, dtype=float)
        self.spreads = np.broadcast_to(np.asarray(spreads, float), (len(self.centres),)).copy()
        if np.any(self.spreads <= 0):
            raise ValueError("RBF spreads must be > 0")
        self.inv_eta2 = 1.0 / self.spreads ** 2

    @classmethod
    def from_config(cls, nc, dim: int = 13) -> "RBFNetwork":
        """Centres on |y| = iota in R^13; eta = spread_factor x median nearest-neighbour distance."""
        c = sphere_centres(nc.nodes, dim, nc.iota, nc.seed)
        eta = nc.spread_factor * median_nn_distance(c) if nc.nodes > 1 else nc.spread_factor * nc.iota
        return cls(c, eta)

    @classmethod
    def for_variant(cls, nc, variant: str) -> "RBFNetwork":
        """The network of a controller variant: :meth:`from_config` (R^13), or :meth:`orbit_phase` for anywhere."""
        return cls.orbit_phase(nc) if variant == "anywhere" else cls.from_config(nc)

    @classmethod
    def orbit_phase(cls, nc) -> "RBFNetwork":
        """The ``anywhere`` network in R^14 (D75-D76): y = iota [x1, x2, cos nu, sin nu] / |chi|.

        The first ``phase_nodes`` centres (the first blocks of Gamma_1, D5) lie evenly on the circle
        iota (0, ..., 0, cos theta_k, sin theta_k), theta_k = 2 pi k / phase_nodes, where y goes as the state
        settles at any true anomaly, with spread phase_spread_factor x their spacing 2 pi iota / phase_nodes;
        the others are the sphere centres of :meth:`from_config` in R^14 (the transient's directions) with
        its spread rule.
        """
        k = int(nc.phase_nodes)
        rest = nc.nodes - k
        parts, eta = [], []
        if k:
            th = 2.0 * np.pi * np.arange(k) / k
            c = np.zeros((k, 14))
            c[:, 12], c[:, 13] = nc.iota * np.cos(th), nc.iota * np.sin(th)
            parts.append(c)
            eta.append(np.full(k, nc.phase_spread_factor * 2.0 * np.pi * nc.iota / k))
        if rest:
            c = sphere_centres(rest, 14, nc.iota, nc.seed)
            parts.append(c)
            eta.append(np.full(rest, nc.spread_factor * (median_nn_distance(c) if rest > 1 else nc.iota)))
        return cls(np.concatenate(parts), np.concatenate(eta))

    @property
    def nodes(self) -> int:
        return len(self.centres)

    def phi(self, y) -> np.ndarray:
        return rbf_phi(np.asarray(y, float), self.centres, self.inv_eta2)
