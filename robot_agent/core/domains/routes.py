"""Deterministic route planning for visiting targets from a depot (the MTSP), pure stdlib.

Rules:
- Points are (x, y); distances are float Euclidean. A route is a list of point indices
  visited in order from the route's anchor (a robot's position) and back to the depot.
- `objective` is "minsum" (total length of all routes) or "minmax" (the longest route).
- Everything is deterministic: ties go to the lower index, loops run in index order, and
  local search stops at a fixed point or after a fixed number of passes.
- From a common depot: a giant tour (nearest neighbour + 2-opt + or-opt), split optimally
  into m non-empty routes by dynamic programming for the objective, then improved by
  relocating single targets between routes and 2-opt within each route.
- From scattered anchors (repair): cheapest insertion for the objective.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence

Point = tuple[float, float]


def _d(a: Point, b: Point) -> float:
    return math.hypot(a[0] - b[0], a[1] - b[1])


def route_length(anchor: Point, depot: Point, pts: Sequence[Point], route: Sequence[int]) -> float:
    if not route:
        return 0.0
    total = _d(anchor, pts[route[0]])
    for a, b in itertools.pairwise(route):
        total += _d(pts[a], pts[b])
    return total + _d(pts[route[-1]], depot)


def _two_opt_path(start: Point, end: Point, pts: Sequence[Point], route: list[int]) -> list[int]:
    """2-opt on an open path start -> route -> end (both ends fixed)."""
    n = len(route)
    if n < 3:
        return route
    r = list(route)
    for _ in range(50):
        improved = False
        nodes = [start, *(pts[i] for i in r), end]
        for i in range(0, n - 1):
            a, b = nodes[i], nodes[i + 1]
            dab = _d(a, b)
            for j in range(i + 2, n + 1):
                c, e = nodes[j], nodes[j + 1]
                delta = _d(a, c) + _d(b, e) - dab - _d(c, e)
                if delta < -1e-9:
                    r[i:j] = reversed(r[i:j])
                    nodes[i + 1 : j + 1] = reversed(nodes[i + 1 : j + 1])
                    b = nodes[i + 1]
                    dab = _d(a, b)
                    improved = True
        if not improved:
            break
    return r


def _or_opt_path(start: Point, end: Point, pts: Sequence[Point], route: list[int]) -> list[int]:
    """Move segments of 1-3 targets elsewhere in the open path while that shortens it."""
    r = list(route)
    for _ in range(20):
        improved = False
        for seg in (1, 2, 3):
            i = 0
            while i + seg <= len(r):
                nodes = [start, *(pts[k] for k in r), end]
                prev, first, last, nxt = nodes[i], nodes[i + 1], nodes[i + seg], nodes[i + seg + 1]
                gain = _d(prev, first) + _d(last, nxt) - _d(prev, nxt)
                moved = r[i : i + seg]
                rest = r[:i] + r[i + seg :]
                rn = [start, *(pts[k] for k in rest), end]
                best, best_at, best_rev = gain - 1e-9, -1, False
                for j in range(len(rn) - 1):
                    p, q = rn[j], rn[j + 1]
                    base = _d(p, q)
                    c1 = _d(p, first) + _d(last, q) - base
                    c2 = _d(p, last) + _d(first, q) - base
                    if c1 < best:
                        best, best_at, best_rev = c1, j, False
                    if c2 < best:
                        best, best_at, best_rev = c2, j, True
                if best_at >= 0:
                    ins = list(reversed(moved)) if best_rev else moved
                    r = rest[:best_at] + ins + rest[best_at:]
                    improved = True
                i += 1
        if not improved:
            break
    return r


def improve_route(anchor: Point, depot: Point, pts: Sequence[Point], route: list[int]) -> list[int]:
    r = _two_opt_path(anchor, depot, pts, route)
    r = _or_opt_path(anchor, depot, pts, r)
    return _two_opt_path(anchor, depot, pts, r)


def _giant_tour(depot: Point, pts: Sequence[Point], targets: Sequence[int]) -> list[int]:
    left = sorted(targets)
    tour: list[int] = []
    cur = depot
    while left:
        k = min(range(len(left)), key=lambda i: (_d(cur, pts[left[i]]), left[i]))
        nxt = left.pop(k)
        tour.append(nxt)
        cur = pts[nxt]
    return improve_route(depot, depot, pts, tour)


def _split(
    depot: Point, pts: Sequence[Point], tour: Sequence[int], m: int, objective: str
) -> list[list[int]]:
    """Optimal split of a giant tour into exactly m non-empty consecutive routes."""
    n = len(tour)
    m = min(m, n)
    pre = [0.0] * n  # path length from tour[0] to tour[i]
    for i in range(1, n):
        pre[i] = pre[i - 1] + _d(pts[tour[i - 1]], pts[tour[i]])

    def seg(i: int, j: int) -> float:  # route of tour[i..j] inclusive
        return _d(depot, pts[tour[i]]) + pre[j] - pre[i] + _d(pts[tour[j]], depot)

    inf = math.inf
    # best[k][j]: best objective covering tour[0..j-1] with k routes
    best = [[inf] * (n + 1) for _ in range(m + 1)]
    arg = [[-1] * (n + 1) for _ in range(m + 1)]
    best[0][0] = 0.0
    for k in range(1, m + 1):
        for j in range(k, n - (m - k) + 1):
            bk, ak = inf, -1
            for i in range(k - 1, j):
                prev = best[k - 1][i]
                if prev == inf:
                    continue
                c = seg(i, j - 1)
                v = prev + c if objective == "minsum" else max(prev, c)
                if v < bk - 1e-12:
                    bk, ak = v, i
            best[k][j], arg[k][j] = bk, ak
    routes: list[list[int]] = []
    j = n
    for k in range(m, 0, -1):
        i = arg[k][j]
        routes.append(list(tour[i:j]))
        j = i
    routes.reverse()
    return routes


def _objective(lengths: Sequence[float], objective: str) -> tuple[float, float]:
    if objective == "minsum":
        return (sum(lengths), max(lengths, default=0.0))
    return (max(lengths, default=0.0), sum(lengths))


def _relocate(
    anchors: Sequence[Point],
    depot: Point,
    pts: Sequence[Point],
    routes: list[list[int]],
    objective: str,
    keep_nonempty: bool,
) -> bool:
    """One best-improvement pass of moving one target to another route (or place)."""
    lengths = [route_length(anchors[k], depot, pts, r) for k, r in enumerate(routes)]
    cur = _objective(lengths, objective)
    best: tuple[tuple[float, float], int, int, int, int] | None = None
    for a, ra in enumerate(routes):
        if keep_nonempty and len(ra) <= 1:
            continue
        for ia, node in enumerate(ra):
            without = ra[:ia] + ra[ia + 1 :]
            la = route_length(anchors[a], depot, pts, without)
            for b, rb in enumerate(routes):
                if b == a:
                    continue
                nodes = [anchors[b], *(pts[k] for k in rb), depot]
                p = pts[node]
                for j in range(len(nodes) - 1):
                    inc = _d(nodes[j], p) + _d(p, nodes[j + 1]) - _d(nodes[j], nodes[j + 1])
                    if not rb:
                        inc = _d(anchors[b], p) + _d(p, depot)
                    trial = list(lengths)
                    trial[a], trial[b] = la, lengths[b] + inc
                    v = _objective(trial, objective)
                    if v[0] < cur[0] - 1e-9 and (best is None or v < best[0]):
                        best = (v, a, ia, b, j)
    if best is None:
        return False
    _, a, ia, b, j = best
    node = routes[a].pop(ia)
    routes[b].insert(j, node)
    return True


def plan_from_depot(
    depot: Point, pts: Sequence[Point], targets: Sequence[int], m: int, objective: str
) -> list[list[int]]:
    """m routes from the depot over `targets` (each non-empty when there are enough)."""
    if not targets:
        return [[] for _ in range(m)]
    tour = _giant_tour(depot, pts, targets)
    candidates = []
    for t in (tour, tour[::-1]):
        routes = _split(depot, pts, t, m, objective)
        while len(routes) < m:
            routes.append([])
        candidates.append(routes)
    anchors = [depot] * m
    out: list[list[int]] = []
    best_v: tuple[float, float] | None = None
    for routes in candidates:
        routes = [improve_route(depot, depot, pts, r) for r in routes]
        for _ in range(60):
            if not _relocate(anchors, depot, pts, routes, objective, keep_nonempty=True):
                break
        routes = [improve_route(depot, depot, pts, r) for r in routes]
        v = _objective([route_length(depot, depot, pts, r) for r in routes], objective)
        if best_v is None or v < best_v:
            best_v, out = v, routes
    return out


def insert_cheapest(
    anchors: Sequence[Point],
    depot: Point,
    pts: Sequence[Point],
    routes: list[list[int]],
    targets: Sequence[int],
    objective: str,
) -> None:
    """Insert `targets` one by one (in index order) where the objective grows least."""
    lengths = [route_length(anchors[k], depot, pts, r) for k, r in enumerate(routes)]
    for node in sorted(targets):
        p = pts[node]
        best: tuple[tuple[float, float], int, int, float] | None = None
        for b, rb in enumerate(routes):
            nodes = [anchors[b], *(pts[k] for k in rb), depot]
            for j in range(len(nodes) - 1):
                inc = _d(nodes[j], p) + _d(p, nodes[j + 1]) - _d(nodes[j], nodes[j + 1])
                trial = list(lengths)
                trial[b] += inc
                v = _objective(trial, objective)
                if best is None or v < best[0]:
                    best = (v, b, j, inc)
        if best is None:
            return
        _, b, j, inc = best
        routes[b].insert(j, node)
        lengths[b] += inc
