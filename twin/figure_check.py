"""What a legible figure needs: the checks the tests make, and the label placement the figures use
to pass them.

Checks, each on a figure after ``fig.canvas.draw()``, each a list of problems (empty when fine):

- ``text_overlaps``: text boxes (titles, axis labels, tick labels, annotations, legends) that overlap;
- ``texts_outside``: text boxes that leave the figure;
- ``points_outside``: data outside its axes (a line's vertex beyond the frame, a marker, scatter
  point or bar not wholly inside it: a marker on the frame is half clipped away);
- ``legends_over_data``: a legend whose box covers a line, a point or a bar of any axes.

``problems(fig)`` runs them all; ``checked()`` checks every figure saved inside it (for figure
functions that save and close their figure). ``spread`` and ``place_labels`` place labels so that
they do not overlap (1-D along an axis, 2-D around the points they name).
"""
from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path

import numpy as np

TOL_PX = 1.0          # overlaps and excursions smaller than this are rounding


def renderer(fig):
    """The figure drawn (layout engines run), and its renderer."""
    fig.canvas.draw()
    return fig.canvas.get_renderer()


def _name(t) -> str:
    return " ".join(t.get_text().split())[:40]


def _text_box(t, r):
    from matplotlib.text import Annotation, Text
    if isinstance(t, Annotation):
        t.update_positions(r)                    # where its text goes (set at draw time)
    return Text.get_window_extent(t, r)          # an annotation's text alone, not its arrow


def _tick_texts(axis):
    lo, hi = sorted(axis.get_view_interval())
    eps = 1e-9 * max(abs(lo), abs(hi), 1.0)
    for tick in axis.get_major_ticks() + axis.get_minor_ticks():
        loc = tick.get_loc()
        if loc is None or not (lo - eps <= loc <= hi + eps):
            continue
        for lab in (tick.label1, tick.label2):
            if lab.get_visible() and lab.get_text().strip():
                yield lab


def text_boxes(fig, r=None) -> list[tuple[str, object]]:
    """(name, display bbox) of every visible text of the figure; a legend counts as one box."""
    r = r or renderer(fig)
    out = []
    for t in fig.texts:
        if t.get_visible() and t.get_text().strip():
            out.append((f"figure text '{_name(t)}'", _text_box(t, r)))
    for leg in fig.legends:
        if leg.get_visible():
            out.append(("figure legend", leg.get_window_extent(r)))
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        where = (ax.get_title() or ax.get_ylabel() or f"axes {fig.axes.index(ax)}")[:30]
        items = [ax.title, ax._left_title, ax._right_title, ax.xaxis.label, ax.yaxis.label,
                 ax.xaxis.get_offset_text(), ax.yaxis.get_offset_text(), *ax.texts]
        for t in items:
            if t.get_visible() and t.get_text().strip():
                out.append((f"'{_name(t)}' in [{where}]", _text_box(t, r)))
        for axis in (ax.xaxis, ax.yaxis):
            if axis.get_visible():
                for t in _tick_texts(axis):
                    out.append((f"tick '{_name(t)}' in [{where}]", _text_box(t, r)))
        leg = ax.get_legend()
        if leg is not None and leg.get_visible():
            out.append((f"legend of [{where}]", leg.get_window_extent(r)))
    return out


def _overlap(a, b, tol=TOL_PX) -> bool:
    return (min(a.x1, b.x1) - max(a.x0, b.x0) > tol) and (min(a.y1, b.y1) - max(a.y0, b.y0) > tol)


def text_overlaps(fig, r=None) -> list[str]:
    boxes = text_boxes(fig, r)
    return [f"{n1} overlaps {n2}" for i, (n1, b1) in enumerate(boxes) for n2, b2 in boxes[i + 1:]
            if _overlap(b1, b2)]


def texts_outside(fig, r=None) -> list[str]:
    w, h = fig.bbox.width, fig.bbox.height
    return [f"{n} leaves the figure" for n, b in text_boxes(fig, r)
            if b.x0 < -TOL_PX or b.y0 < -TOL_PX or b.x1 > w + TOL_PX or b.y1 > h + TOL_PX]


def _marker_px(line, fig) -> float:
    m = line.get_marker()
    if m in (None, "", "None", " ", "none"):
        return 0.0
    return 0.5 * line.get_markersize() * fig.dpi / 72.0


def _bars(ax):
    """The bars of an axes (a bar chart's rectangles, in data coordinates)."""
    from matplotlib.container import BarContainer
    for c in ax.containers:
        if isinstance(c, BarContainer):
            yield from c.patches


def _data(ax):
    """(kind, display points (n×2), radius px, artist) of the axes' data: line vertices (and
    markers), scatter points, bar corners."""
    fig = ax.figure
    for line in ax.lines:
        if not line.get_visible():
            continue
        xy = np.asarray(line.get_xydata(), dtype=float).reshape(-1, 2)
        xy = xy[np.isfinite(xy).all(axis=1)]
        if len(xy):
            yield "line", line.get_transform().transform(xy), _marker_px(line, fig), line
    for col in ax.collections:
        offs = np.asarray(col.get_offsets(), dtype=float).reshape(-1, 2)
        if not col.get_visible() or not len(offs) or type(col).__name__ != "PathCollection":
            continue
        offs = offs[np.isfinite(offs).all(axis=1)]
        sizes = col.get_sizes()
        r = 0.5 * float(np.sqrt(np.max(sizes))) * fig.dpi / 72.0 if len(sizes) else 0.0
        if len(offs):
            yield "point", col.get_offset_transform().transform(offs), r, col
    for p in _bars(ax):
        if not p.get_visible():
            continue
        x, y, w, h = p.get_x(), p.get_y(), p.get_width(), p.get_height()
        c = np.array([[x, y], [x + w, y], [x, y + h], [x + w, y + h]], dtype=float)
        c = c[np.isfinite(c).all(axis=1)]
        if len(c):
            yield "bar", ax.transData.transform(c), 0.0, p


def points_outside(fig, margin_px: float = 0.5, r=None) -> list[str]:
    """Data beyond its axes' frame: a line vertex more than TOL_PX outside, a marker or scatter
    point not wholly inside (its radius + ``margin_px``), a bar corner outside."""
    r = r or renderer(fig)
    bad = []
    for ax in fig.axes:
        if not ax.get_visible():
            continue
        box = ax.bbox
        for kind, xy, rad, art in _data(ax):
            inset = rad + margin_px if rad > 0 else -TOL_PX
            out = ((xy[:, 0] < box.x0 + inset) | (xy[:, 0] > box.x1 - inset)
                   | (xy[:, 1] < box.y0 + inset) | (xy[:, 1] > box.y1 - inset))
            if out.any():
                label = art.get_label() if not str(art.get_label()).startswith("_") else type(art).__name__
                where = (ax.get_title() or ax.get_ylabel() or f"axes {fig.axes.index(ax)}")[:30]
                bad.append(f"{int(out.sum())} of {len(xy)} {kind} points of '{label}' outside [{where}]")
    return bad


def legends_over_data(fig, r=None) -> list[str]:
    """Legends whose box (less TOL_PX) covers a line, a marker, a scatter point or a bar of any axes
    (within that axes' frame: what is clipped away is not covered)."""
    from matplotlib.transforms import Bbox
    r = r or renderer(fig)
    legends = [("figure legend", leg) for leg in fig.legends]
    legends += [(f"legend of [{(ax.get_title() or ax.get_ylabel())[:30]}]", ax.get_legend()) for ax in fig.axes
                if ax.get_legend() is not None]
    bad = []
    for name, leg in legends:
        if not leg.get_visible():
            continue
        lb = leg.get_window_extent(r)
        for ax in fig.axes:
            ab = ax.bbox
            x0, y0 = max(lb.x0, ab.x0) + TOL_PX, max(lb.y0, ab.y0) + TOL_PX
            x1, y1 = min(lb.x1, ab.x1) - TOL_PX, min(lb.y1, ab.y1) - TOL_PX
            if x1 <= x0 or y1 <= y0:
                continue
            region = Bbox([[x0, y0], [x1, y1]])
            for kind, xy, rad, art in _data(ax):
                if kind == "line" and rad == 0.0:
                    path = art.get_transform().transform_path(art.get_path())
                    hit = path.intersects_bbox(region, filled=False)
                elif kind == "bar":
                    hit = _overlap(Bbox([xy.min(axis=0), xy.max(axis=0)]), region, 0.0)
                else:
                    hit = bool(((xy[:, 0] + rad > x0) & (xy[:, 0] - rad < x1)
                                & (xy[:, 1] + rad > y0) & (xy[:, 1] - rad < y1)).any())
                    if kind == "line" and not hit:
                        hit = art.get_linestyle() not in ("None", "", " ") and art.get_transform() \
                            .transform_path(art.get_path()).intersects_bbox(region, filled=False)
                if hit:
                    label = art.get_label() if not str(art.get_label()).startswith("_") else type(art).__name__
                    bad.append(f"{name} covers '{label}'")
    return bad


def problems(fig, margin_px: float = 0.5) -> list[str]:
    """Every check on a figure (drawn once)."""
    r = renderer(fig)
    return (text_overlaps(fig, r) + texts_outside(fig, r) + points_outside(fig, margin_px, r)
            + legends_over_data(fig, r))


@contextmanager
def checked(margin_px: float = 0.5):
    """``with checked() as found: draw()`` → ``found``: [(file name, problems, figure)] of every
    figure saved inside (checked as saved, before its function closes it)."""
    from matplotlib.figure import Figure
    found: list[tuple[str, list[str], object]] = []
    save = Figure.savefig

    def savefig(self, fname, *args, **kw):
        out = save(self, fname, *args, **kw)
        found.append((Path(str(fname)).name, problems(self, margin_px), self))
        return out
    Figure.savefig = savefig
    try:
        yield found
    finally:
        Figure.savefig = save


# --- placement ------------------------------------------------------------------------------
def spread(centres, sizes, lo: float = -np.inf, hi: float = np.inf, gap: float = 0.0) -> list[float]:
    """New centres (in the input order) of intervals of the given sizes, each as near its wanted
    centre as the others allow, none overlapping (``gap`` between neighbours), within [lo, hi]
    where they fit: neighbours that collide move apart as one block about their mean."""
    n = len(centres)
    order = sorted(range(n), key=lambda i: centres[i])
    blocks: list[list] = []                      # [members (in order), left edge]
    for i in order:
        blocks.append([[i], centres[i] - sizes[i] / 2])
        while len(blocks) > 1:
            (m0, s0), (m1, s1) = blocks[-2], blocks[-1]
            if s0 + sum(sizes[j] for j in m0) + gap * len(m0) <= s1:
                break
            m, off, offs = m0 + m1, 0.0, []
            for j in m:
                offs.append(off)
                off += sizes[j] + gap
            blocks[-2:] = [[m, float(np.mean([centres[j] - sizes[j] / 2 - o for j, o in zip(m, offs)]))]]
    pos = [0.0] * n
    for m, left in blocks:
        for j in m:
            pos[j] = left + sizes[j] / 2
            left += sizes[j] + gap
    prev = lo
    for j in order:                              # into [lo, hi], keeping the order
        pos[j] = max(pos[j], prev + sizes[j] / 2)
        prev = pos[j] + sizes[j] / 2 + gap
    nxt = hi
    for j in reversed(order):
        pos[j] = min(pos[j], nxt - sizes[j] / 2)
        nxt = pos[j] - sizes[j] / 2 - gap
    return pos


_DIRECTIONS = ((1, 0), (1, 1), (1, -1), (0, 1), (0, -1), (-1, 0), (-1, 1), (-1, -1))


def place_labels(ax, xy, texts, avoid=(), fontsize: float = 7, radii_pt=(3, 8, 14, 22), marker_pt: float = 6,
                 crowded: str = "place", **text_kw) -> list:
    """Annotate each point ``xy[k]`` (data coordinates) with ``texts[k]`` beside it, where the
    label's box stays inside the axes and clear of the labels placed before, of every point's
    marker (``marker_pt`` across) and of the display boxes in ``avoid``; a label placed beyond the
    first ring gets a thin leader. Where no spot is free, ``crowded="place"`` puts the label at the
    first spot all the same, ``"skip"`` leaves it out (None in the list returned). Call it once the
    axes' limits and the figure's layout are final (the placement is in display units)."""
    from matplotlib.transforms import Bbox
    fig = ax.figure
    r = fig.canvas.get_renderer()
    k = fig.dpi / 72.0
    pts = ax.transData.transform(np.asarray(xy, dtype=float).reshape(-1, 2))
    half = 0.5 * marker_pt * k
    taken = list(avoid) + [Bbox([[x - half, y - half], [x + half, y + half]]) for x, y in pts]
    box = ax.bbox
    out = []
    for (px, py), (x, y), s in zip(pts, xy, texts):
        probe = ax.text(0, 0, s, fontsize=fontsize, transform=None, ha="left", va="bottom", **text_kw)
        tb = _text_box(probe, r)
        probe.remove()
        w, h = tb.width, tb.height
        choice = None
        for ring, rad in enumerate(radii_pt):
            d = rad * k
            for ux, uy in _DIRECTIONS:
                x0 = px + d if ux > 0 else px - d - w if ux < 0 else px - w / 2
                y0 = py + d if uy > 0 else py - d - h if uy < 0 else py - h / 2
                cand = Bbox([[x0, y0], [x0 + w, y0 + h]])
                if (cand.x0 >= box.x0 + 1 and cand.x1 <= box.x1 - 1 and cand.y0 >= box.y0 + 1
                        and cand.y1 <= box.y1 - 1 and not any(_overlap(cand, b, 0.0) for b in taken)):
                    choice = (ring, cand)
                    break
            if choice:
                break
        if choice is None and crowded == "skip":
            out.append(None)
            continue
        if choice is None:                        # nowhere free: the first spot, kept inside the frame
            x0 = min(max(px + radii_pt[0] * k, box.x0 + 1), box.x1 - 1 - w)
            y0 = min(max(py + radii_pt[0] * k, box.y0 + 1), box.y1 - 1 - h)
            choice = (0, Bbox([[x0, y0], [x0 + w, y0 + h]]))
        ring, cand = choice
        lead = dict(arrowprops=dict(arrowstyle="-", color="0.55", lw=0.5, shrinkA=0, shrinkB=half)) if ring else {}
        out.append(ax.annotate(s, (x, y), xytext=((cand.x0 - px) / k, (cand.y0 - py) / k), textcoords="offset points",
                               ha="left", va="bottom", fontsize=fontsize, **lead, **text_kw))
        taken.append(cand)
    return out
