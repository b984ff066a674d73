"""Route every wire of a placed layout orthogonally round the elements (A* on a grid).

Every symbol and every text is an obstacle on the routing grid, so no wire is drawn
through an element or over a text. A source with several consumers is routed as one
tree (each further branch starts anywhere on the tree, with a junction dot), the way
a patch diagram draws a fan-out. Costs: a grid step 1, a bend 3, crossing another
net's straight wire 4, and running along, bending on or touching the port of another
net 60, so those happen only where nothing else fits. Nets are routed short ones
first. The result for each wire is its full polyline from the source port to the
destination port, which the SVG draws and the tests check.
"""
from __future__ import annotations

import heapq
from dataclasses import dataclass

from .symbols import GRID

STEP, BEND, CROSS, CLASH, NEAR = 1, 3, 4, 60, 1
_DIRS = {"E": 0, "S": 1, "W": 2, "N": 3}
_DX = (1, 0, -1, 0)
_DY = (0, 1, 0, -1)


@dataclass
class Route:
    wire: object              # patchfile.Wire
    src: str                  # source node id (an element or a reference terminal)
    points: list              # [(x, y)] corners from the source port to the input port
    junction: tuple | None    # where this branch leaves the net's tree, if it does


class _Grid:
    def __init__(self, lay):
        self.nx = int(lay.width // GRID) + 2
        self.ny = int(lay.height // GRID) + 2
        n = self.nx * self.ny
        self.blocked = bytearray(n)
        self.near = bytearray(n)
        self.occ: dict = {}
        for node in lay.nodes.values():
            b = node.box
            self._block(b.x, b.y, b.x + b.w, b.y + b.h, margin=True)
        for grp in lay.groups:      # keep wires off the group outlines where they can
            b = grp.box
            for x in range(int(b.x // GRID), int((b.x + b.w) // GRID) + 1):
                for y in (b.y, b.y + b.h):
                    self._near(x, int(round(y / GRID)))
            for y in range(int(b.y // GRID), int((b.y + b.h) // GRID) + 1):
                for x in (b.x, b.x + b.w):
                    self._near(int(round(x / GRID)), y)
        for t in lay.texts():
            b = t.box
            self._block(b.x - 2, b.y - 2, b.x + b.w + 2, b.y + b.h + 2)
        for ix in range(self.nx):                  # the outer ring: no step leaves the grid
            self.blocked[ix] = self.blocked[n - 1 - ix] = 1
        for iy in range(self.ny):
            self.blocked[iy * self.nx] = self.blocked[iy * self.nx + self.nx - 1] = 1

    def _near(self, ix, iy):
        if 0 <= ix < self.nx and 0 <= iy < self.ny:
            self.near[iy * self.nx + ix] = 2

    def idx(self, x, y):
        return int(round(y / GRID)) * self.nx + int(round(x / GRID))

    def xy(self, i):
        return (i % self.nx) * GRID, (i // self.nx) * GRID

    def _block(self, x0, y0, x1, y1, margin=False):
        import math
        ix0, ix1 = max(0, math.ceil(x0 / GRID)), min(self.nx - 1, math.floor(x1 / GRID))
        iy0, iy1 = max(0, math.ceil(y0 / GRID)), min(self.ny - 1, math.floor(y1 / GRID))
        for iy in range(iy0, iy1 + 1):
            row = iy * self.nx
            for ix in range(ix0, ix1 + 1):
                self.blocked[row + ix] = 1
        if margin:
            for iy in range(max(0, iy0 - 1), min(self.ny, iy1 + 2)):
                for ix in range(max(0, ix0 - 1), min(self.nx, ix1 + 2)):
                    self.near[iy * self.nx + ix] = 1

    def step(self, i, d):
        x, y = i % self.nx + _DX[d], i // self.nx + _DY[d]
        if 0 <= x < self.nx and 0 <= y < self.ny:
            return y * self.nx + x
        return -1

    def mark(self, path, net):
        for a, b in zip(path, path[1:]):
            axis = 1 if abs(a - b) == 1 else 2
            for i in (a, b):
                o = self.occ.setdefault(i, {})
                o[net] = o.get(net, 0) | axis

    def reserve(self, i, net):
        o = self.occ.setdefault(i, {})
        o[net] = 3


def _astar(g: _Grid, starts, goal, net):
    """Cheapest path from any (index, dir|None, cost) start to ``goal``; index list.

    A state is index * 5 + direction (4: no direction yet, at a branch of the tree).
    The grid's outer ring is blocked, so a step never leaves the grid.
    """
    nx = g.nx
    gx, gy = goal % nx, goal // nx
    offs = (1, nx, -1, -nx)
    heap, best, parent = [], {}, {}
    for i, d, c in starts:
        key = i * 5 + (4 if d is None else d)
        if c < best.get(key, 1e18):
            best[key] = c
            parent[key] = -1
            heapq.heappush(heap, (c + abs(i % nx - gx) + abs(i // nx - gy), c, key))
    occ, blocked, near = g.occ, g.blocked, g.near
    while heap:
        f, c, key = heapq.heappop(heap)
        if c > best[key]:
            continue
        i, d = divmod(key, 5)
        if i == goal:
            out = []
            while key != -1:
                out.append(key // 5)
                key = parent[key]
            return out[::-1]
        here = occ.get(i)
        foreign_here = here is not None and any(n != net for n in here)
        for nd in range(4):
            if d != 4 and nd == (d + 2) % 4:
                continue
            j = i + offs[nd]
            if blocked[j] and j != goal:
                continue
            cost = c + STEP + near[j]
            if d != 4 and nd != d:
                cost += BEND + (CLASH if foreign_here else 0)
            o = occ.get(j)
            if o is not None:
                axis = 1 if nd in (0, 2) else 2
                for n, axes in o.items():
                    if n != net:
                        cost += CLASH if (axes & axis or axes == 3) else CROSS
            nkey = j * 5 + nd
            if cost < best.get(nkey, 1e18):
                best[nkey] = cost
                parent[nkey] = key
                heapq.heappush(heap, (cost + abs(j % nx - gx) + abs(j // nx - gy), cost, nkey))
    return None


def _corners(pts):
    out = [pts[0]]
    for k in range(1, len(pts) - 1):
        a, b, c = out[-1], pts[k], pts[k + 1]
        if (a[0] == b[0] == c[0]) or (a[1] == b[1] == c[1]):
            continue
        out.append(b)
    out.append(pts[-1])
    return out


def route_all(lay) -> list:
    """Route every wire of ``lay`` (a layout.Layout); sets and returns lay.routes."""
    g = _Grid(lay)
    nets: dict = {}
    for w, src in lay.wires:
        nets.setdefault(src, []).append(w)

    def port(node_id, key):
        x, y, side = lay.nodes[node_id].port(key)
        i = g.idx(x, y)
        return i, _DIRS[side], g.step(i, _DIRS[side])

    ends = {}
    for src, ws in nets.items():
        _, _, access = port(src, "out")
        g.reserve(access, src)
        for w in ws:
            _, _, acc = port(w.dst, (w.port, w.index))
            g.reserve(acc, src)
            ends[id(w)] = acc

    def span(item):
        src, ws = item
        i, _, _ = port(src, "out")
        return min(abs(g.xy(i)[0] - g.xy(ends[id(w)])[0]) + abs(g.xy(i)[1] - g.xy(ends[id(w)])[1])
                   for w in ws)

    routes = []
    for src, ws in sorted(nets.items(), key=span):
        p0, d0, a0 = port(src, "out")
        tree_parent = {a0: p0, p0: None}
        order = sorted(ws, key=lambda w: abs(g.xy(ends[id(w)])[0] - g.xy(a0)[0]) +
                       abs(g.xy(ends[id(w)])[1] - g.xy(a0)[1]))
        for w in order:
            pi, pd, acc = port(w.dst, (w.port, w.index))
            first = len(tree_parent) == 2
            if first:
                starts = [(a0, d0, 0)]
            else:
                starts = [(i, None, 0) for i in tree_parent if i != p0]
            path = _astar(g, starts, acc, src)
            if path is None:    # a wall of obstacles: draw it straight, the test will say so
                path = [a0, acc]
            head = []
            k = tree_parent.get(path[0])
            while k is not None:
                head.append(k)
                k = tree_parent.get(k)
            full = head[::-1] + path + [pi]
            junction = None if first else g.xy(path[0])
            for a, b in zip(path, path[1:]):
                tree_parent.setdefault(b, a)
            g.mark(path + [pi], src)
            routes.append(Route(w, src, _corners([g.xy(i) for i in full]), junction))
    key = {id(w): k for k, (w, _) in enumerate(lay.wires)}
    routes.sort(key=lambda r: key[id(r.wire)])
    lay.routes = routes
    return routes
