"""Ravigneaux gear set: geometry, lumped meshes and rigid-limit ratios.

Convention (docs/model.md §3): all angles absolute, one positive direction;
phi_x = theta_x - theta_C is a member's angle relative to the carrier. Each
mesh has a deflection along its line of action, linear in the angles,

    delta = g · theta      (g = d delta / d theta, a row over the DOFs)

and a force F = k·delta + c·d(delta)/dt, giving the generalised torques
Q = -F·g. Every mesh couples two gears *and* the carrier. With all delta = 0
the kinematics reduce to the lever relations

    w_S1 = i1·w_R + (1 - i1)·w_C,   i1 = -r_R/r_S1
    w_S2 = i2·w_R + (1 - i2)·w_C,   i2 = +r_R/r_S2
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .layout import INDEX, N_DOF, LONG_PLANETS, SHORT_PLANETS


@dataclass(frozen=True)
class GearGeometry:
    """Base radii [m], planet masses [kg] and spin inertias [kg m^2]."""
    r_ring: float
    r_sun1: float
    r_sun2: float
    r_long: float
    r_short: float
    orbit_long_m: float
    orbit_short_m: float
    m_long_kg: float
    m_short_kg: float
    j_long_kgm2: float
    j_short_kgm2: float
    n_planets: int

    @property
    def i1(self) -> float:
        return -self.r_ring / self.r_sun1

    @property
    def i2(self) -> float:
        return self.r_ring / self.r_sun2

    @property
    def orbit_inertia_kgm2(self) -> float:
        """Planets' orbit inertia sum(m·r_c²), carried by the carrier."""
        return self.n_planets * (self.m_long_kg * self.orbit_long_m**2
                                 + self.m_short_kg * self.orbit_short_m**2)


def geometry(gear: dict) -> GearGeometry:
    """Base radii from tooth numbers and module; planet mass/inertia as solid steel cylinders."""
    z, g = gear["teeth"], gear["geometry"]
    for key, val in z.items():
        if not (isinstance(val, int) and val > 0):
            raise ValueError(f"gearset.teeth.{key} must be a positive integer, got {val!r}")
    m = g["module_mm"] * 1e-3
    cos_a = math.cos(math.radians(g["pressure_angle_deg"]))
    pitch = {k: 0.5 * m * v for k, v in z.items()}
    base = {k: v * cos_a for k, v in pitch.items()}

    def cylinder(r, width_mm):
        mass = g["steel_density_kg_m3"] * math.pi * r**2 * width_mm * 1e-3
        return mass, 0.5 * mass * r**2

    m_b, j_b = cylinder(pitch["long_planet"], g["face_width_long_mm"])
    m_a, j_a = cylinder(pitch["short_planet"], g["face_width_short_mm"])
    return GearGeometry(
        r_ring=base["ring"], r_sun1=base["sun1"], r_sun2=base["sun2"],
        r_long=base["long_planet"], r_short=base["short_planet"],
        orbit_long_m=pitch["sun1"] + pitch["long_planet"],
        orbit_short_m=pitch["sun2"] + pitch["short_planet"],
        m_long_kg=m_b, m_short_kg=m_a, j_long_kgm2=j_b, j_short_kgm2=j_a,
        n_planets=int(g["planets_per_set"]),
    )


@dataclass(frozen=True)
class Mesh:
    name: str
    g: np.ndarray        # d delta / d theta over all DOFs (layout.DOFS order), [m]
    stiffness_N_m: float
    damping_N_s_m: float


def mesh_jacobians(geo: GearGeometry) -> list[tuple[str, np.ndarray]]:
    """The 12 line-of-action Jacobians g (4 meshes per planet pair), docs/model.md §3."""
    out = []
    c = INDEX["carrier"]
    for n, (pa, pb) in enumerate(zip(SHORT_PLANETS, LONG_PLANETS), start=1):
        a, b = INDEX[pa], INDEX[pb]
        rows = {
            f"S1-Pb{n}": {INDEX["sun1"]: geo.r_sun1, b: geo.r_long},     # external
            f"R-Pb{n}": {INDEX["ring"]: geo.r_ring, b: -geo.r_long},     # internal
            f"S2-Pa{n}": {INDEX["sun2"]: geo.r_sun2, a: geo.r_short},    # external
            f"Pa{n}-Pb{n}": {a: geo.r_short, b: geo.r_long},             # external
        }
        for name, coeffs in rows.items():
            g = np.zeros(N_DOF)
            for i, r in coeffs.items():
                g[i] = r
            g[c] = -sum(coeffs.values())   # phi_x = theta_x - theta_C
            out.append((name, g))
    return out


def meshes(geo: GearGeometry, gear: dict, inertias: np.ndarray) -> list[Mesh]:
    """Meshes with stiffness and damping c = 2·zeta·sqrt(k·m_eq), m_eq = 1/sum(g_i²/J_i)."""
    k = gear["mesh"]["stiffness_N_m"]
    zeta = gear["mesh"]["damping_ratio"]
    out = []
    for name, g in mesh_jacobians(geo):
        nz = g != 0.0
        m_eq = 1.0 / np.sum(g[nz] ** 2 / inertias[nz])
        out.append(Mesh(name, g, k, 2.0 * zeta * math.sqrt(k * m_eq)))
    return out


def mesh_matrices(mesh_list: list[Mesh]) -> tuple[np.ndarray, np.ndarray]:
    """Stiffness and damping matrices sum(k·g·gᵀ), sum(c·g·gᵀ) over all DOFs."""
    K = np.zeros((N_DOF, N_DOF))
    C = np.zeros((N_DOF, N_DOF))
    for m in mesh_list:
        K += m.stiffness_N_m * np.outer(m.g, m.g)
        C += m.damping_N_s_m * np.outer(m.g, m.g)
    return K, C


def rigid_velocities(geo: GearGeometry, w_ring: float, w_carrier: float) -> dict[str, float]:
    """Speeds of all gear-set members with every mesh deflection zero [rad/s]."""
    w = {
        "carrier": w_carrier, "ring": w_ring,
        "sun1": geo.i1 * w_ring + (1 - geo.i1) * w_carrier,
        "sun2": geo.i2 * w_ring + (1 - geo.i2) * w_carrier,
    }
    # R-Pb: r_R·phi_R = r_b·phi_b ; Pa-Pb: r_a·phi_a = -r_b·phi_b
    phi_b = geo.r_ring * (w_ring - w_carrier) / geo.r_long
    phi_a = -geo.r_long * phi_b / geo.r_short
    for pa, pb in zip(SHORT_PLANETS, LONG_PLANETS):
        w[pb] = w_carrier + phi_b
        w[pa] = w_carrier + phi_a
    return w


def add_meshes_to_exudyn(mbs, nodes: list[int], meshes: list, fuse: bool = True) -> list[int]:
    """The gear meshes in Exudyn: each a 3-coordinate spring-damper (gear, gear, carrier) along its
    line of action, stiffness k·g·gᵀ and damping c·g·gᵀ (:func:`mesh_matrices`); with ``fuse`` the
    twelve are summed into one native ObjectGenericODE2 over the gear-set nodes (same equations,
    one item: faster). ``nodes``: the Node1D of every DOF (bodies.layout order). Returns the objects."""
    import exudyn as exu
    from exudyn.itemInterface import ObjectGenericODE2

    from .layout import GEARSET_DOFS
    objects = []
    for group in ([meshes] if fuse else [[m] for m in meshes]):
        K, C = mesh_matrices(group)
        idx = [INDEX[d] for d in GEARSET_DOFS if np.any(K[INDEX[d]] != 0.0)]
        objects.append(mbs.AddObject(ObjectGenericODE2(
            name="meshes" if fuse else f"mesh {group[0].name}",
            nodeNumbers=[nodes[i] for i in idx],
            massMatrix=exu.MatrixContainer(np.zeros((len(idx), len(idx)))),
            stiffnessMatrix=exu.MatrixContainer(K[np.ix_(idx, idx)]),
            dampingMatrix=exu.MatrixContainer(C[np.ix_(idx, idx)]))))
    return objects
