"""Place the elements of a parsed patch: a layered (Sugiyama-style) layout per section.

The layout is a pure function of the parsed patch, its wire list (``Patch.wires()``)
and the texts written beside the elements (labels, pot settings, peaks). Why our own
code and not a library: see docs/DRAWING.md ("Why our own layout").

1. Groups: the patch file's own sections. A comment line ``# --- title`` in
   [elements] starts one (consecutive such lines make one title); a patch without them
   is one group. The copying system's sections are the thesis's equations.
2. Blocks: an element and the feedback element drawn above it (a pot or multiplier in
   fb= whose inputs all come from that element), mirrored so the loop reads right to
   left, as analog programmers draw a feedback path. Each +1 / -1 input gets its own
   small reference terminal block, as on a patch diagram.
3. Layers: feedback wires (back edges of a depth-first search in file order) are set
   aside, every block gets the longest-path layer, and blocks without inputs in the
   group are pulled right next to what they feed. Columns run left to right.
4. Order in a column: barycentre sweeps, starting from file order.
5. Coordinates: columns as wide as their widest block plus a routing channel that
   grows with the wires crossing it; blocks stacked in order, nudged toward their
   neighbours; groups in file order down one column, or two (``_columns``). Everything sits
   on the routing grid.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

from ..blocks import KINDS
from ..blocks.base import REFERENCES
from .symbols import GRID, Shape, shape, text_width

HEADING_SIZE, TITLE_SIZE, TEXT_SIZE = 14, 12, 10
GROUP_GAP = 6 * GRID          # between groups, for the wires that leave them
MARGIN = 8 * GRID             # left and right channels round the whole drawing
COLUMN_GAP = 12 * GRID        # between two columns of groups, for the wires between them
COLUMN_RATIO = 2.0            # two columns when one would be this many times taller than wide
_SECTION_RE = re.compile(r"^\s*#\s*---+\s*(.*?)\s*-*\s*$")


@dataclass
class Box:
    x: float
    y: float
    w: float
    h: float

    def overlaps(self, o: "Box") -> bool:
        return (self.x < o.x + o.w and o.x < self.x + self.w and
                self.y < o.y + o.h and o.y < self.y + self.h)


@dataclass
class Text:
    """One line of text with its box (for the overlap checks) and its class."""

    text: str
    x: float                  # left edge
    y: float                  # baseline
    size: float
    cls: str

    @property
    def box(self) -> Box:
        return Box(self.x, self.y - self.size * 0.8, text_width(self.text, self.size),
                   self.size * 1.05)


@dataclass
class Node:
    """A placed symbol: an element, or a reference terminal (kind "ref")."""

    id: str
    kind: str
    decl: object
    shape: Shape
    x: float = 0
    y: float = 0
    texts: list = field(default_factory=list)
    group: int = 0

    @property
    def box(self) -> Box:
        return Box(self.x, self.y, self.shape.w, self.shape.h)

    def port(self, key):
        dx, dy, side = self.shape.ports[key] if key != "out" else self.shape.out
        return self.x + dx, self.y + dy, side


@dataclass
class Group:
    title: str
    ids: list
    box: Box | None = None
    title_text: Text | None = None


@dataclass
class Layout:
    nodes: dict                       # id -> Node (elements and reference terminals)
    groups: list
    wires: list                       # (Wire, source node id) in patch order
    width: float = 0
    height: float = 0
    routes: list = field(default_factory=list)   # filled by route.route_all
    heading: Text | None = None

    def texts(self):
        out = [self.heading] if self.heading is not None else []
        out += [g.title_text for g in self.groups if g.title_text is not None]
        for n in self.nodes.values():
            out.extend(n.texts)
        return out


def sections(patch) -> list:
    """[(title, [element ids])] from the ``# ---`` comment lines of [elements]."""
    starts = []
    in_elements, last = False, -2
    for n, raw in enumerate(patch.lines, start=1):
        s = raw.strip()
        if s.startswith("["):
            in_elements = s.lower().startswith("[elements")
            continue
        m = _SECTION_RE.match(raw) if in_elements else None
        if m:
            if last == n - 1 and starts:
                starts[-1] = (starts[-1][0], (starts[-1][1] + " " + m.group(1)).strip())
            else:
                starts.append((n, m.group(1)))
            last = n
    groups = []
    for d in patch.elements:
        title = None
        for line, t in starts:
            if line < d.loc.line:
                title = (line, t)
        if not groups or groups[-1][0] != title:
            groups.append((title, []))
        groups[-1][1].append(d.id)
    return [(t[1] if t else "", ids) for t, ids in groups]


def ref_id(wire) -> str:
    return f"REF{wire.src}:{wire.dst}.{wire.port}.{wire.index}"


def _feedback_satellites(patch, wires) -> dict:
    """host id -> feedback element id drawn above it."""
    into = {}
    for w in wires:
        if not w.logic:
            into.setdefault(w.dst, []).append(w)
    sats = {}
    for w in wires:
        if w.port != "fb" or w.src in REFERENCES:
            continue
        src = patch.element(w.src)
        if src is None or not KINDS[src.kind].feedback_element:
            continue
        ins = into.get(w.src, [])
        if ins and all(i.src == w.dst for i in ins) and w.src not in sats.values():
            sats[w.dst] = w.src
    return sats


def _node_texts(node, texts_for):
    """Texts under a symbol: pot setting, label, peak (first line on the grid below)."""
    lines = texts_for(node.decl) if node.decl is not None else []
    gap = 2 * GRID if any(side == "S" for *_, side in node.shape.ports.values()) else 0
    y = node.y + node.shape.h + gap + TEXT_SIZE + 2
    out = []
    cx = node.x + node.shape.w / 2
    for text, cls in lines:
        w = text_width(text, TEXT_SIZE)
        out.append(Text(text, cx - w / 2, y, TEXT_SIZE, cls))
        y += TEXT_SIZE + 3
    return out


def _text_extent(node, texts_for):
    """(width, height) the texts under a node need."""
    lines = texts_for(node.decl) if node.decl is not None else []
    gap = 2 * GRID if any(side == "S" for *_, side in node.shape.ports.values()) else 0
    w = max([text_width(t, TEXT_SIZE) for t, _ in lines] + [0])
    h = (gap + len(lines) * (TEXT_SIZE + 3) + 4) if lines else 0
    return w, h


@dataclass
class _Block:
    """A unit of the layered layout: a node and the feedback node above it."""

    id: str
    main: Node
    sat: Node | None = None
    layer: int = 0
    order: float = 0
    bary: float = 0
    w: int = 0
    h: int = 0
    y: int = 0
    anchor: int = 0           # from the block's top to the main symbol's centre


    def place(self, x, y, texts_for):
        """Put the block's top-left at (x, y) (grid points); set the nodes' texts."""
        top = y
        if self.sat is not None:
            self.sat.x = x + _snap((self.w - self.sat.shape.w) / 2)
            self.sat.y = top
            top += _snap(self.sat.shape.h + _text_extent(self.sat, texts_for)[1]) + 3 * GRID
        self.main.x = x + _snap((self.w - self.main.shape.w) / 2)
        self.main.y = top
        for n in (self.main, self.sat):
            if n is not None:
                n.texts = _node_texts(n, texts_for)


def _snap(v):
    return int(round(v / GRID)) * GRID


def _size_block(b, texts_for):
    ws, hs = [], 0
    for n in (b.sat, b.main):
        if n is None:
            continue
        tw, th = _text_extent(n, texts_for)
        ws.append(max(n.shape.w, tw))
        hs += _snap(n.shape.h + th)
    if b.sat is not None:
        hs += 3 * GRID
    b.anchor = b.main.shape.h // 2
    if b.sat is not None:
        b.anchor += _snap(b.sat.shape.h + _text_extent(b.sat, texts_for)[1]) + 3 * GRID
    b.w = _snap(max(ws) + GRID + 4)
    b.h = _snap(hs + GRID + 4)


def layout(patch, texts_for=lambda decl: [], heading: str = "") -> Layout:
    """Place every element of ``patch`` (texts_for(decl) -> [(text, css class)] under it),
    under a ``heading`` line."""
    wires = patch.wires()
    sats = _feedback_satellites(patch, wires)
    sat_of = {v: k for k, v in sats.items()}
    nodes, blocks, block_of = {}, {}, {}
    groups = [Group(t, ids) for t, ids in sections(patch)]
    group_of = {i: g for g, grp in enumerate(groups) for i in grp.ids}
    ports = {}
    for w in wires:
        ports.setdefault(w.dst, []).append((w.port, w.index))
    for d in patch.elements:
        nodes[d.id] = Node(d.id, d.kind, d, shape(d, ports.get(d.id, []), d.id in sat_of),
                           group=group_of[d.id])
    for d in patch.elements:
        if d.id in sat_of:
            continue
        blocks[d.id] = _Block(d.id, nodes[d.id], nodes.get(sats.get(d.id)))
        block_of[d.id] = d.id
        if d.id in sats:
            block_of[sats[d.id]] = d.id
    placed_wires = []
    for w in wires:
        src = w.src
        if w.src in REFERENCES:
            src = ref_id(w)
            g = group_of[w.dst]
            nodes[src] = Node(src, "ref", None, Shape("ref", 2 * GRID, 4 * GRID,
                                                      out=(2 * GRID, 2 * GRID, "E")), group=g)
            blocks[src] = _Block(src, nodes[src])
            block_of[src] = src
            groups[g].ids.append(src)
        placed_wires.append((w, src))
    for b in blocks.values():
        _size_block(b, texts_for)
    lay = Layout(nodes, groups, placed_wires)
    edges = [(block_of[s], block_of[w.dst]) for w, s in placed_wires
             if block_of[s] != block_of[w.dst]]
    top = GRID * 2
    if heading:
        lay.heading = Text(heading, MARGIN - 2 * GRID, top + HEADING_SIZE, HEADING_SIZE,
                           "heading")
        top += 4 * GRID
    members = []
    for grp in groups:       # each group placed at (MARGIN, 0), moved into its column below
        ids = [i for i in dict.fromkeys(block_of[i] for i in grp.ids)]
        gb = [blocks[i] for i in ids]
        local = [(a, b) for a, b in edges if a in ids and b in ids]
        _layers(gb, local)
        _order(gb, local)
        title_h = 2 * GRID + (2 * GRID if grp.title else 0)
        gw, gh = _coordinates(gb, local, edges, MARGIN, title_h, texts_for)
        grp.box = Box(MARGIN - GRID * 2, 0, gw + 4 * GRID, gh + title_h + GRID)
        if grp.title:
            grp.title_text = Text(grp.title, MARGIN - GRID, TITLE_SIZE + 4, TITLE_SIZE,
                                  "group-title")
            grp.box.w = max(grp.box.w, _snap(grp.title_text.box.w + 3 * GRID))
        members.append([n for b in gb for n in (b.main, b.sat) if n is not None])
    width, height = _columns(groups, members, top)
    if lay.heading is not None:
        width = max(width, lay.heading.box.x + lay.heading.box.w)
    lay.width = _snap(width + MARGIN)
    lay.height = height + 2 * GRID
    return lay


def _columns(groups, members, top):
    """Stack the groups in file order in one column, or two when one would be tall and
    narrow (split where the columns' heights are most even); returns (right, bottom)."""
    heights = [g.box.h + GROUP_GAP for g in groups]
    widest = max(g.box.w for g in groups)
    split = len(groups)
    if sum(heights) > COLUMN_RATIO * widest and len(groups) > 1:
        split = min(range(1, len(groups)),
                    key=lambda k: max(sum(heights[:k]), sum(heights[k:])))
    x, right, bottom = 0, 0, top
    for col in (range(0, split), range(split, len(groups))):
        if not col:
            continue
        y = top
        for k in col:
            _shift(groups[k], members[k], x, y)
            y = _snap(y + heights[k])
            right = max(right, groups[k].box.x + groups[k].box.w)
        bottom = max(bottom, y - GROUP_GAP)
        x = _snap(right - MARGIN + 2 * GRID + COLUMN_GAP)
    return right, bottom


def _shift(grp, nodes, dx, dy):
    """Move a placed group (its box, title, symbols and their texts) by (dx, dy)."""
    grp.box.x += dx
    grp.box.y += dy
    if grp.title_text is not None:
        grp.title_text.x += dx
        grp.title_text.y += dy
    for n in nodes:
        n.x += dx
        n.y += dy
        for t in n.texts:
            t.x += dx
            t.y += dy


def _layers(gb, local):
    """Longest-path layers with back edges set aside, sources pulled right."""
    ids = [b.id for b in gb]
    succ = {i: [] for i in ids}
    for a, b in local:
        succ[a].append(b)
    state, forward = {}, set()

    def dfs(u):
        state[u] = 1
        for v in succ[u]:
            if state.get(v) is None:
                forward.add((u, v))
                dfs(v)
            elif state[v] == 2:
                forward.add((u, v))
        state[u] = 2

    for i in ids:
        if i not in state:
            dfs(i)
    pred = {i: [] for i in ids}
    fsucc = {i: [] for i in ids}
    for a, b in forward:
        pred[b].append(a)
        fsucc[a].append(b)
    layer = {}

    def depth(u):
        if u not in layer:
            layer[u] = 1 + max((depth(p) for p in pred[u]), default=-1)
        return layer[u]

    for i in ids:
        depth(i)
    for i in sorted(ids, key=lambda i: -layer[i]):
        if fsucc[i] and not pred[i]:
            layer[i] = min(layer[s] for s in fsucc[i]) - 1
    for b in gb:
        b.layer = layer[b.id]


def _order(gb, local, sweeps=4):
    """Barycentre ordering within each layer."""
    by_layer = {}
    for k, b in enumerate(gb):
        b.order = k
        by_layer.setdefault(b.layer, []).append(b)
    byid = {b.id: b for b in gb}
    nbr = {b.id: [] for b in gb}
    for a, c in local:
        nbr[a].append(c)
        nbr[c].append(a)
    layers = sorted(by_layer)
    for s in range(sweeps):
        seq = layers if s % 2 == 0 else layers[::-1]
        for L in seq:
            col = by_layer[L]
            side = L - 1 if s % 2 == 0 else L + 1
            for b in col:
                ns = [byid[n].order for n in nbr[b.id] if byid[n].layer == side]
                b.bary = sum(ns) / len(ns) if ns else b.order
            col.sort(key=lambda b: (b.bary, b.order))
            for k, b in enumerate(col):
                b.order = k


def _coordinates(gb, local, edges, x0, y0, texts_for):
    """Place the group's blocks from (x0, y0); returns (width, height)."""
    layers = sorted({b.layer for b in gb})
    cols = {L: sorted([b for b in gb if b.layer == L], key=lambda b: b.order) for L in layers}
    # routing channel after each column: a track per wire that may run through it
    crossing = {L: 0 for L in layers}
    pos = {L: k for k, L in enumerate(layers)}
    lay_of = {b.id: b.layer for b in gb}
    for a, b in edges:
        la, lb = lay_of.get(a), lay_of.get(b)
        if la is None and lb is None:
            continue
        if la is None or lb is None:
            crossing[layers[-1] if la is not None else layers[0]] += 1
            continue
        lo, hi = sorted((pos[la], pos[lb]))
        for k in range(lo, max(hi, lo + 1)):
            crossing[layers[min(k, len(layers) - 1)]] += 1
    x = x0
    colx = {}
    for L in layers:
        colx[L] = x
        x += max(b.w for b in cols[L]) + GRID * (3 + min(crossing[L], 12))
    # vertical: stack, then nudge toward connected blocks' centres
    nbr = {b.id: [] for b in gb}
    for a, b in local:
        nbr[a].append(b)
        nbr[b].append(a)
    for L in layers:
        yy = y0
        for b in cols[L]:
            b.y = yy
            yy += b.h + GRID
    byid = {b.id: b for b in gb}
    for it in range(8):
        seq = layers if it % 2 == 0 else layers[::-1]
        for L in seq:
            col = cols[L]
            want = []
            for b in col:
                ns = [byid[n].y + byid[n].anchor for n in nbr[b.id] if byid[n].layer != L]
                want.append(sum(ns) / len(ns) - b.anchor if ns else b.y)
            _pack(col, want, y0)
    height = 0
    for L in layers:
        for b in cols[L]:
            b.place(colx[L] + _snap((max(c.w for c in cols[L]) - b.w) / 2), b.y, texts_for)
            height = max(height, b.y + b.h - y0)
    return x - x0, height


def _pack(col, want, y0):
    """Move blocks to their wanted y keeping order and spacing (a one-pass projection)."""
    ys = [max(y0, _snap(w)) for w in want]
    for k in range(1, len(col)):
        ys[k] = max(ys[k], ys[k - 1] + col[k - 1].h + GRID)
    # pull the column back up where the packing pushed its mean below the wanted mean
    shift = _snap(sum(ys) / len(ys) - sum(max(y0, w) for w in want) / len(want))
    if shift > 0:
        top = ys[0] - y0
        shift = min(shift, top)
        ys = [v - shift for v in ys]
    for b, v in zip(col, ys):
        b.y = v
