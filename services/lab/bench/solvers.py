"""Yardsticks for the MTSP, never used by the robots.

- `ortools_mtsp`: OR-Tools routing (the optional `bench` extra), m vehicles from the
  depot, every vehicle visits at least one city; min-sum minimises the total arc cost,
  min-max the longest route (a span cost on a distance dimension, arc costs as
  tie-break). Path-cheapest-arc start, guided local search, a wall-clock time limit:
  best effort, not a proof of optimality. Distances are scaled to integers (x100).
- `ssi_auction`: the sequential single-item auction baseline (Koenig et al.): in each
  round every robot bids for every unallocated target the increase of its objective if
  it inserted the target at the best place of its tour (min-sum: its tour's length
  increase; min-max: its tour's new length); the lowest bid wins (ties: lower target,
  then lower robot). Centralised and lossless: it shows what the market rule achieves.
"""

from __future__ import annotations

from services.lab.bench.instances import TspInstance, tour_length


class SolverUnavailable(RuntimeError):
    pass


def ortools_mtsp(
    inst: TspInstance, m: int, objective: str, time_limit_s: float = 10.0
) -> list[list[int]]:
    try:
        from ortools.constraint_solver import pywrapcp, routing_enums_pb2
    except ImportError:
        raise SolverUnavailable(
            "OR-Tools is not installed: pip install 'mrcf[bench]' (ortools==9.15.6755)"
        ) from None
    n = inst.n
    scale = 100
    mat = [[round(inst.dist(i, j) * scale) for j in range(n)] for i in range(n)]
    manager = pywrapcp.RoutingIndexManager(n, m, 0)
    routing = pywrapcp.RoutingModel(manager)

    def cb(a: int, b: int) -> int:
        return int(mat[manager.IndexToNode(a)][manager.IndexToNode(b)])

    transit = routing.RegisterTransitCallback(cb)
    routing.SetArcCostEvaluatorOfAllVehicles(transit)
    if objective == "minmax":
        routing.AddDimension(transit, 0, 10**9, True, "dist")
        routing.GetDimensionOrDie("dist").SetGlobalSpanCostCoefficient(1000)
    solver = routing.solver()
    for v in range(m):
        solver.Add(routing.NextVar(routing.Start(v)) != routing.End(v))
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    params.local_search_metaheuristic = (
        routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
    )
    params.time_limit.FromMilliseconds(int(time_limit_s * 1000))
    sol = routing.SolveWithParameters(params)
    if sol is None:
        raise SolverUnavailable("OR-Tools found no solution within the time limit")
    tours: list[list[int]] = []
    for v in range(m):
        idx = routing.Start(v)
        tour = [0]
        idx = sol.Value(routing.NextVar(idx))
        while not routing.IsEnd(idx):
            tour.append(manager.IndexToNode(idx))
            idx = sol.Value(routing.NextVar(idx))
        tour.append(0)
        tours.append(tour)
    return tours


def ssi_auction(inst: TspInstance, m: int, objective: str) -> list[list[int]]:
    tours = [[0, 0] for _ in range(m)]
    lengths = [0.0] * m
    left = set(range(1, inst.n))
    d = inst.dist
    while left:
        best: tuple[float, float, int, int, float] | None = None
        for c in sorted(left):
            for r, t in enumerate(tours):
                ins, at = min(
                    (d(t[j], c) + d(c, t[j + 1]) - d(t[j], t[j + 1]), j) for j in range(len(t) - 1)
                )
                bid = ins if objective == "minsum" else lengths[r] + ins
                # every robot must end with a city: empty tours bid first while cities last
                key = 0 if len(t) == 2 and len(left) <= sum(len(x) == 2 for x in tours) else 1
                cand = (float(key), bid, c, r, float(at))
                if best is None or cand[:4] < (best[0], best[1], best[2], best[3]):
                    best = (float(key), bid, c, r, float(at))
        assert best is not None
        _, _, c, r, at_f = best
        j = int(at_f)
        tours[r].insert(j + 1, c)
        lengths[r] = tour_length(inst, tours[r])
        left.discard(c)
    return tours
