"""The driveline's rotational degrees of freedom, in one fixed order.

Every body is a 1-DOF rotor with an absolute angle, one positive rotation
direction for all (docs/model.md §2). The vehicle is *referred to the ring*: its
coordinate is theta_v = i0·x_v / r_v (rad) and its inertia m_v·r_v²/i0², so
the TI shaft is a plain 1:1 torsional spring between ring and vehicle.
"""
DOFS = (
    "engine", "carrier", "sun1", "mg1", "sun2", "mg2", "ring",
    "pa1", "pa2", "pa3", "pb1", "pb2", "pb3", "vehicle",
)
INDEX = {name: i for i, name in enumerate(DOFS)}
N_DOF = len(DOFS)
SHORT_PLANETS = ("pa1", "pa2", "pa3")
LONG_PLANETS = ("pb1", "pb2", "pb3")
GEARSET_DOFS = ("carrier", "sun1", "sun2", "ring") + SHORT_PLANETS + LONG_PLANETS
