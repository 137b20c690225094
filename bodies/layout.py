"""The layouts of the model's vectors: the driveline's rotational degrees of freedom in one
fixed order, and :class:`Layout`, the one declaration of a kernel's named vector (parameters,
state, log) from which its index constants, named views and checks come.

Every body is a 1-DOF rotor with an absolute angle, one positive rotation
direction for all (docs/model.md §2). The vehicle is *referred to the ring*: its
coordinate is theta_v = i0·x_v / r_v (rad) and its inertia m_v·r_v²/i0², so
the TI shaft is a plain 1:1 torsional spring between ring and vehicle.
"""
from __future__ import annotations

from collections import namedtuple

import numpy as np

DOFS = (
    "engine", "carrier", "sun1", "mg1", "sun2", "mg2", "ring",
    "pa1", "pa2", "pa3", "pb1", "pb2", "pb3", "vehicle",
)
INDEX = {name: i for i, name in enumerate(DOFS)}
N_DOF = len(DOFS)
SHORT_PLANETS = ("pa1", "pa2", "pa3")
LONG_PLANETS = ("pb1", "pb2", "pb3")
GEARSET_DOFS = ("carrier", "sun1", "sun2", "ring") + SHORT_PLANETS + LONG_PLANETS


# --- named vectors ----------------------------------------------------------------------------------

class Layout:
    """One named vector's declaration (as Drake's named vectors): its fields in order, each one
    value or a block of values, and optionally a tail of variable length after them. From it come

    * ``index``: a namedtuple of each field's position (a block's first; the tail's start under
      the tail's name). A module-level ``index`` is a compile-time constant for numba, so kernels
      write ``P[EP.ts]`` and compile to the literal position;
    * ``view(vec)``: an object with one attribute per field over ``vec`` (a value reads as a float
      and writes into ``vec``; a block reads as the numpy view of its values);
    * ``pack(values, tail)``: the vector of a dict of every field's value, checked (no missing or
      unknown name, each block of its size);
    * ``check(vec)``: the length checked (at least ``size`` with a tail, else exactly ``size``).

    A new setting is one line in the declaration plus its use in the law.
    """

    def __init__(self, name: str, fields, tail: str | None = None):
        self.name = name
        self.fields, self.sizes = [], {}
        pos = 0
        offsets = []
        for f in fields:
            key, n = (f, 1) if isinstance(f, str) else (f[0], int(f[1]))
            if key in self.sizes or not key.isidentifier() or key.startswith("_") or n < 1:
                raise ValueError(f"layout {name}: bad or repeated field {key!r}")
            self.fields.append(key)
            self.sizes[key] = n
            offsets.append(pos)
            pos += n
        self.size = pos
        self.tail = tail
        names = self.fields + ([tail] if tail else [])
        self.index = namedtuple(name, names)(*offsets, *([pos] if tail else []))
        self.names = tuple(self.fields)
        self._view_class = None

    def __len__(self) -> int:
        return self.size

    def __repr__(self) -> str:
        return f"Layout({self.name!r}, {len(self.fields)} fields, size {self.size}{', tail ' + self.tail if self.tail else ''})"

    def slice(self, field: str) -> slice:
        i = getattr(self.index, field)
        return slice(i, i + self.sizes[field])

    def zeros(self, tail_size: int = 0) -> np.ndarray:
        return np.zeros(self.size + tail_size)

    def pack(self, values: dict, tail=()) -> np.ndarray:
        """The vector of ``values`` (every field by name) followed by ``tail``."""
        missing = [k for k in self.fields if k not in values]
        unknown = [k for k in values if k not in self.sizes]
        if missing or unknown:
            raise ValueError(f"layout {self.name}: missing {missing}, unknown {unknown}")
        if len(tail) and not self.tail:
            raise ValueError(f"layout {self.name}: has no tail")
        vec = np.empty(self.size + len(tail))
        for k in self.fields:
            v = np.asarray(values[k], dtype=float).ravel()
            if v.size != self.sizes[k]:
                raise ValueError(f"layout {self.name}: field {k!r} has {v.size} values, declared {self.sizes[k]}")
            vec[self.slice(k)] = v
        vec[self.size:] = np.asarray(tail, dtype=float).ravel()
        return vec

    def check(self, vec) -> np.ndarray:
        """``vec`` if its length fits the layout, else ValueError."""
        n = len(vec)
        if n < self.size or (not self.tail and n != self.size):
            raise ValueError(f"layout {self.name}: a vector of {n} values, declared "
                             f"{self.size}{' and a tail' if self.tail else ''}")
        return vec

    def unpack(self, vec) -> dict:
        """Field name -> value (a float) or block (a list) of ``vec``."""
        self.check(vec)
        return {k: (float(vec[self.index[i]]) if self.sizes[k] == 1 else [float(x) for x in vec[self.slice(k)]])
                for i, k in enumerate(self.fields)}

    def view(self, vec):
        """An object with one attribute per field over ``vec`` (no copy: it reads and writes ``vec``)."""
        if self._view_class is None:
            self._view_class = _view_class(self)
        return self._view_class(self.check(vec))


def _view_class(layout: Layout):
    def value(i):
        return property(lambda self: float(self.vec[i]), lambda self, v: self.vec.__setitem__(i, v))

    def block(s):
        return property(lambda self: self.vec[s], lambda self, v: self.vec.__setitem__(s, v))

    attrs = {"__slots__": ("vec",), "__init__": lambda self, vec: object.__setattr__(self, "vec", vec),
             "__repr__": lambda self: f"<{layout.name} {layout.unpack(self.vec)}>", "layout": layout}
    for k in layout.fields:
        i = getattr(layout.index, k)
        attrs[k] = value(i) if layout.sizes[k] == 1 else block(layout.slice(k))
    return type(f"{layout.name}_view", (), attrs)
