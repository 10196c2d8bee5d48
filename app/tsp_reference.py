"""A near-optimal reference for open TSP paths: OR-Tools routing with guided local search.

Used only to measure uvd's own heuristic (tests, ``uvd bench planning``); ``ortools`` is a
development dependency.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from uvd.errors import ConfigError


def reference_path(
    points: NDArray[np.float64], first: int, seconds: float = 2.0
) -> NDArray[np.int64]:
    """An open path from ``first`` through every point, after ``seconds`` of local search."""
    try:
        from ortools.constraint_solver import pywrapcp, routing_enums_pb2
    except ImportError:
        raise ConfigError("the TSP reference needs ortools: pip install -e '.[dev]'") from None
    n = len(points)
    d = np.linalg.norm(points[:, None] - points[None], axis=2)
    scale = 1e6
    cost = np.zeros((n + 1, n + 1), np.int64)  # node n: a free end, reached at no cost
    cost[:n, :n] = np.round(d * scale).astype(np.int64)
    mgr = pywrapcp.RoutingIndexManager(n + 1, 1, [first], [n])
    routing = pywrapcp.RoutingModel(mgr)

    def cb(i: int, j: int) -> int:
        return int(cost[mgr.IndexToNode(i), mgr.IndexToNode(j)])

    routing.SetArcCostEvaluatorOfAllVehicles(routing.RegisterTransitCallback(cb))
    params = pywrapcp.DefaultRoutingSearchParameters()
    params.first_solution_strategy = routing_enums_pb2.FirstSolutionStrategy.PATH_CHEAPEST_ARC
    params.local_search_metaheuristic = (
        routing_enums_pb2.LocalSearchMetaheuristic.GUIDED_LOCAL_SEARCH
    )
    params.time_limit.FromMilliseconds(int(seconds * 1000))
    sol = routing.SolveWithParameters(params)
    if sol is None:
        raise RuntimeError("OR-Tools found no route")
    order = []
    idx = routing.Start(0)
    while not routing.IsEnd(idx):
        order.append(mgr.IndexToNode(idx))
        idx = sol.Value(routing.NextVar(idx))
    return np.asarray(order, np.int64)
