"""Benchmark readers: public files read as they are; bad files get a clear error."""

from __future__ import annotations

from pathlib import Path

import pytest

from services.lab.bench.instances import (
    BENCH_DIR,
    InstanceError,
    TspInstance,
    minmax_reference,
    minsum_reference,
    read_mrta,
    read_tsplib,
    tours_problems,
)


def test_public_files_read() -> None:
    inst = read_tsplib(BENCH_DIR / "mtsplib" / "eil51.tsp")
    assert inst.name == "eil51" and inst.n == 51 and inst.coords[0] == (37.0, 52.0)
    assert minsum_reference("eil51", 2) == 435.17
    assert minmax_reference("eil51", 2) == 222.73
    m = read_mrta(BENCH_DIR / "mrta-precedence" / "problem_instance_1p_000000.json")
    assert m.n_robots == 3 and m.n_tasks == 10 and m.precedence == ((7, 3),)


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("junk\n", "KEY : value"),
        ("NAME : x\nDIMENSION : 2\nEDGE_WEIGHT_TYPE : EUC_2D\n", "no NODE_COORD_SECTION"),
        ("DIMENSION : 2\nEDGE_WEIGHT_TYPE : GEO\nNODE_COORD_SECTION\n1 0 0\n2 1 1\n", "GEO"),
        ("DIMENSION : 3\nEDGE_WEIGHT_TYPE : EUC_2D\nNODE_COORD_SECTION\n1 0 0\n2 1 1\n", "1..3"),
        ("DIMENSION : 2\nEDGE_WEIGHT_TYPE : EUC_2D\nNODE_COORD_SECTION\n1 0 a\n", "numbers"),
    ],
)
def test_bad_tsplib(tmp_path: Path, text: str, needle: str) -> None:
    f = tmp_path / "bad.tsp"
    f.write_text(text)
    with pytest.raises(InstanceError, match=needle):
        read_tsplib(f)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(InstanceError, match="cannot read"):
        read_tsplib(tmp_path / "nope.tsp")


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("{", "not JSON"),
        ("[]", "JSON object"),
        ('{"Q": [[1]]}', "missing"),
    ],
)
def test_bad_mrta(tmp_path: Path, text: str, needle: str) -> None:
    f = tmp_path / "bad.json"
    f.write_text(text)
    with pytest.raises(InstanceError, match=needle):
        read_mrta(f)


def test_tour_checks() -> None:
    inst = TspInstance("t", ((0, 0), (1, 0), (0, 1), (1, 1)))
    assert tours_problems(inst, [[0, 1, 2, 0], [0, 3, 0]], 2) == []
    assert tours_problems(inst, [[0, 1, 2, 3, 0], [0, 0]], 2)  # empty salesman
    assert tours_problems(inst, [[0, 1, 2, 0], [0, 2, 3, 0]], 2)  # city twice
    assert tours_problems(inst, [[0, 1, 0], [0, 3, 0]], 2)  # city missing
