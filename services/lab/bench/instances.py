"""Readers for the benchmark instances of `benchmarks/` and tour checks.

Rules:
- TSPLIB: `NAME`, `DIMENSION`, `EDGE_WEIGHT_TYPE : EUC_2D` and a `NODE_COORD_SECTION` of
  `index x y` lines, ended by `EOF` or the end of the file. Node 1 is the depot.
  Distances are float Euclidean (mTSPLib's convention: no rounding).
- MRTA (Bichler's format): `Q` robots x skills, `R` tasks x skills (0/1), `T_e`, `T_t`,
  `task_locations`, `precedence_constraints`, optional `published_optimal_makespan`.
  Task 0 and the last task are the start and end depots.
- Every reader raises `InstanceError` naming the file and the problem; it never returns a
  half-read instance.
- A set of MTSP tours is valid when each is a closed walk from the depot (node 0 in the
  0-based indices used here), every city appears exactly once over all tours, and every
  salesman has at least one city.
"""

from __future__ import annotations

import itertools
import json
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

# The repository ships a copy of the public instances (benchmarks/README.md gives their
# provenance); MRCF_BENCH_DIR points elsewhere, e.g. at a newer copy.
BENCH_DIR = Path(
    os.environ.get("MRCF_BENCH_DIR", Path(__file__).resolve().parents[3] / "benchmarks")
)


class InstanceError(ValueError):
    """A benchmark file that cannot be read as what it claims to be."""


@dataclass(frozen=True)
class TspInstance:
    name: str
    coords: tuple[tuple[float, float], ...]  # index 0 is the depot

    @property
    def n(self) -> int:
        return len(self.coords)

    def dist(self, i: int, j: int) -> float:
        (x1, y1), (x2, y2) = self.coords[i], self.coords[j]
        return math.hypot(x1 - x2, y1 - y2)


def read_tsplib(path: str | os.PathLike[str]) -> TspInstance:
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise InstanceError(f"{p}: cannot read: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise InstanceError(f"{p}: not a text file") from None
    header: dict[str, str] = {}
    coords: dict[int, tuple[float, float]] = {}
    in_coords = False
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line:
            continue
        if line == "EOF":
            break
        if in_coords:
            parts = line.split()
            if len(parts) != 3:
                raise InstanceError(f"{p}:{lineno}: expected 'index x y', got {line!r}")
            try:
                idx, x, y = int(parts[0]), float(parts[1]), float(parts[2])
            except ValueError:
                raise InstanceError(f"{p}:{lineno}: not numbers: {line!r}") from None
            if not (math.isfinite(x) and math.isfinite(y)):
                raise InstanceError(f"{p}:{lineno}: coordinates must be finite")
            if idx in coords:
                raise InstanceError(f"{p}:{lineno}: node {idx} given twice")
            coords[idx] = (x, y)
            continue
        if line.startswith("NODE_COORD_SECTION"):
            in_coords = True
            continue
        if ":" not in line:
            raise InstanceError(f"{p}:{lineno}: expected 'KEY : value', got {line!r}")
        key, _, value = line.partition(":")
        header[key.strip().upper()] = value.strip()
    if not in_coords:
        raise InstanceError(f"{p}: no NODE_COORD_SECTION: not a TSPLIB coordinate file")
    ewt = header.get("EDGE_WEIGHT_TYPE")
    if ewt != "EUC_2D":
        raise InstanceError(f"{p}: EDGE_WEIGHT_TYPE {ewt!r} not supported (only EUC_2D)")
    if "DIMENSION" not in header:
        raise InstanceError(f"{p}: no DIMENSION")
    try:
        dim = int(header["DIMENSION"])
    except ValueError:
        raise InstanceError(f"{p}: DIMENSION {header['DIMENSION']!r} is not an integer") from None
    if dim < 2:
        raise InstanceError(f"{p}: DIMENSION must be >= 2")
    if sorted(coords) != list(range(1, dim + 1)):
        raise InstanceError(f"{p}: expected nodes 1..{dim}, got {len(coords)} nodes")
    name = header.get("NAME") or p.stem
    return TspInstance(name, tuple(coords[i] for i in range(1, dim + 1)))


# --- MTSP tours ------------------------------------------------------------------------


def tour_length(inst: TspInstance, tour: Sequence[int]) -> float:
    return sum(inst.dist(a, b) for a, b in itertools.pairwise(tour))


def tours_cost(inst: TspInstance, tours: Sequence[Sequence[int]], objective: str) -> float:
    lengths = [tour_length(inst, t) for t in tours]
    if objective == "minsum":
        return sum(lengths)
    if objective == "minmax":
        return max(lengths, default=0.0)
    raise ValueError(f"unknown objective {objective!r}")


def tours_problems(inst: TspInstance, tours: Sequence[Sequence[int]], m: int) -> list[str]:
    """Why these tours are not a valid MTSP solution (empty: valid)."""
    out: list[str] = []
    if len(tours) != m:
        out.append(f"{len(tours)} tours for {m} salesmen")
    seen: dict[int, int] = {}
    for k, t in enumerate(tours):
        if len(t) < 3 or t[0] != 0 or t[-1] != 0:
            out.append(f"tour {k} is not a closed tour from the depot with a city: {list(t)}")
        for c in t[1:-1]:
            if not 1 <= c < inst.n:
                out.append(f"tour {k} visits unknown node {c}")
            elif c in seen:
                out.append(f"city {c} visited by tours {seen[c]} and {k}")
            else:
                seen[c] = k
    missing = sorted(set(range(1, inst.n)) - set(seen))
    if missing:
        out.append(f"{len(missing)} cities never visited: {missing[:10]}")
    return out


# --- reference values ------------------------------------------------------------------


def _jsonl(path: Path) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    if path.exists():
        for line in path.read_text().splitlines():
            if line.strip():
                rows.append(json.loads(line))
    return rows


def minsum_reference(name: str, m: int, bench_dir: Path = BENCH_DIR) -> float | None:
    """The best known min-sum value (CP-SAT, benchmarks README); None if unknown."""
    best: float | None = None
    d = bench_dir / "mtsplib"
    for f in ("minsum_cpsat_ours.jsonl", "minsum_cpsat_ours_240s.jsonl"):
        for row in _jsonl(d / f):
            if row.get("instance") == name and row.get("m") == m:
                v = float(row["minsum_int_scaled"])
                best = v if best is None else min(best, v)
    return best


def minsum_proven_optimal(name: str, m: int, bench_dir: Path = BENCH_DIR) -> bool:
    d = bench_dir / "mtsplib"
    return any(
        row.get("instance") == name and row.get("m") == m and row.get("status") == "OPTIMAL"
        for f in ("minsum_cpsat_ours.jsonl", "minsum_cpsat_ours_240s.jsonl")
        for row in _jsonl(d / f)
    )


def minmax_reference(name: str, m: int, bench_dir: Path = BENCH_DIR) -> float | None:
    """The published min-max upper bound (best verified tour file); None if unknown."""
    vals = [
        float(row["minmax"])
        for row in _jsonl(bench_dir / "mtsplib" / "minmax_tours_verified.jsonl")
        if row.get("instance") == name and row.get("m") == m and row.get("valid")
    ]
    return min(vals) if vals else None


# --- MRTA ------------------------------------------------------------------------------


@dataclass(frozen=True)
class MrtaInstance:
    name: str
    skills: tuple[frozenset[int], ...]  # per robot
    required: tuple[frozenset[int], ...]  # per task, 0 and last are the depots
    exec_time: tuple[float, ...]
    travel: tuple[tuple[float, ...], ...]
    locations: tuple[tuple[float, float], ...]
    precedence: tuple[tuple[int, int], ...]
    optimum: float | None

    @property
    def n_tasks(self) -> int:
        return len(self.required)

    @property
    def n_robots(self) -> int:
        return len(self.skills)


def _matrix01(p: Path, key: str, v: object, cols: int | None) -> list[list[int]]:
    if not isinstance(v, list) or not v:
        raise InstanceError(f"{p}: {key} must be a non-empty list of 0/1 rows")
    rows: list[list[int]] = []
    for i, row in enumerate(v):
        if not isinstance(row, list) or any(x not in (0, 1) or isinstance(x, bool) for x in row):
            raise InstanceError(f"{p}: {key}[{i}] must be a list of 0/1")
        if cols is not None and len(row) != cols:
            raise InstanceError(f"{p}: {key}[{i}] has {len(row)} skills, expected {cols}")
        rows.append(row)
    return rows


def read_mrta(path: str | os.PathLike[str]) -> MrtaInstance:
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except OSError as exc:
        raise InstanceError(f"{p}: cannot read: {exc.strerror or exc}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InstanceError(f"{p}: not JSON: {exc}") from None
    if not isinstance(data, dict):
        raise InstanceError(f"{p}: expected a JSON object")
    for key in ("Q", "R", "T_e", "T_t", "task_locations", "precedence_constraints"):
        if key not in data:
            raise InstanceError(f"{p}: missing {key!r}")
    q = _matrix01(p, "Q", data["Q"], None)
    ns = len(q[0])
    q = _matrix01(p, "Q", data["Q"], ns)
    r = _matrix01(p, "R", data["R"], ns)
    n = len(r)
    if n < 3:
        raise InstanceError(f"{p}: R needs the two depots and at least one task")
    te = data["T_e"]
    if not isinstance(te, list) or len(te) != n or not all(_num(x) and x >= 0 for x in te):
        raise InstanceError(f"{p}: T_e must be {n} non-negative numbers")
    tt = data["T_t"]
    if (
        not isinstance(tt, list)
        or len(tt) != n
        or not all(isinstance(row, list) and len(row) == n for row in tt)
        or not all(_num(x) and x >= 0 for row in tt for x in row)
    ):
        raise InstanceError(f"{p}: T_t must be a {n}x{n} matrix of non-negative numbers")
    loc = data["task_locations"]
    if (
        not isinstance(loc, list)
        or len(loc) != n
        or not all(isinstance(xy, list) and len(xy) == 2 and all(_num(c) for c in xy) for xy in loc)
    ):
        raise InstanceError(f"{p}: task_locations must be {n} [x, y] pairs")
    prec = data["precedence_constraints"]
    if not isinstance(prec, list) or not all(
        isinstance(c, list) and len(c) == 2 and all(type(i) is int and 0 < i < n - 1 for i in c)
        for c in prec
    ):
        raise InstanceError(f"{p}: precedence_constraints must be [i, j] pairs of task indices")
    opt = data.get("published_optimal_makespan")
    if opt is not None and not _num(opt):
        raise InstanceError(f"{p}: published_optimal_makespan must be a number")
    skills = tuple(frozenset(s for s, v in enumerate(row) if v) for row in q)
    required = tuple(frozenset(s for s, v in enumerate(row) if v) for row in r)
    union = frozenset().union(*skills)
    for k, req in enumerate(required):
        if not req <= union:
            raise InstanceError(f"{p}: task {k} needs skills {sorted(req - union)} no robot has")
    return MrtaInstance(
        name=p.stem,
        skills=skills,
        required=required,
        exec_time=tuple(float(x) for x in te),
        travel=tuple(tuple(float(x) for x in row) for row in tt),
        locations=tuple((float(a), float(b)) for a, b in loc),
        precedence=tuple((int(a), int(b)) for a, b in prec),
        optimum=float(opt) if opt is not None else None,
    )


def _num(x: object) -> bool:
    return (type(x) is int or type(x) is float) and math.isfinite(x)
