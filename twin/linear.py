"""Independent numpy linear model of the driveline (for eigen-analysis and the
static preload of the initial state).

M·q'' + C·q' + K·q = f with the meshes, shafts, TI shaft, the TDS at its
stage-1 rate and (optionally) brake B1 as its sticking bristle spring.
"""
from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from bodies.layout import INDEX, N_DOF

from .parameters import PlantParams


def matrices(p: PlantParams, carrier_locked: bool, tds_stuck: bool = False, tds_stage: int = 1
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """M, C, K. ``carrier_locked``: B1 sticking (its bristle spring to ground);
    ``tds_stuck``: the TDS friction washers sticking (their bristle spring adds to the damper's
    rate); ``tds_stage``: the damper's rate at small twist (1: k1) or in its second stage (2: k2)."""
    M = np.diag(p.inertia)
    K, C = (np.zeros((N_DOF, N_DOF)) for _ in range(2))
    from bodies.gearset import mesh_matrices
    Km, Cm = mesh_matrices(p.meshes)
    K += Km
    C += Cm

    def couple(i, j, k, c):
        g = np.zeros(N_DOF)
        g[i], g[j] = -1.0, 1.0
        K[:] += k * np.outer(g, g)
        C[:] += c * np.outer(g, g)

    for s in p.springs:
        couple(s.i, s.j, s.k, s.c)
    couple(INDEX["engine"], INDEX["carrier"], p.tds["k1"] if tds_stage == 1 else p.tds["k2"], p.tds["c"])
    if tds_stuck:
        couple(INDEX["engine"], INDEX["carrier"], p.tds["k_stick"], p.tds["c_stick"])
    if carrier_locked:
        c = INDEX["carrier"]
        K[c, c] += p.brake["sticking_stiffness_Nm_rad"]
        C[c, c] += p.brake["sticking_damping_Nm_s_rad"]
    return M, C, K


def undamped_frequencies_Hz(p: PlantParams, carrier_locked: bool, tds_stuck: bool = False) -> np.ndarray:
    """Sorted undamped natural frequencies [Hz] (rigid-body modes give ~0)."""
    M, _, K = matrices(p, carrier_locked, tds_stuck)
    w2 = sla.eigh(K, M, eigvals_only=True)
    return np.sqrt(np.abs(w2)) / (2.0 * np.pi)


def rigid_mode(p: PlantParams, carrier_locked: bool) -> np.ndarray:
    """Velocity pattern of the drive mode, scaled to unit ring speed (carrier still if locked)."""
    M, _, K = matrices(p, carrier_locked)
    w2, vecs = sla.eigh(K, M)
    phi = vecs[:, int(np.argmin(np.abs(w2)))]
    return phi / phi[INDEX["ring"]]


def quasi_static_deflection(p: PlantParams, force: np.ndarray, carrier_locked: bool
                            ) -> tuple[np.ndarray, float, np.ndarray]:
    """Deflections of the uniformly accelerating driveline under constant torques.

    Solves K·q = f - a·M·phi with a = phiᵀf / phiᵀMphi (the rigid-mode
    acceleration) and phiᵀ·M·q = 0. Returns (q, a, phi).
    """
    M, _, K = matrices(p, carrier_locked)
    phi = rigid_mode(p, carrier_locked)
    a = float(phi @ force) / float(phi @ M @ phi)
    rhs = force - a * (M @ phi)
    n = N_DOF
    A = np.zeros((n + 1, n + 1))
    A[:n, :n] = K
    A[:n, n] = M @ phi
    A[n, :n] = M @ phi
    sol = np.linalg.solve(A, np.append(rhs, 0.0))
    return sol[:n], a, phi
