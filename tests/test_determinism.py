"""Same seed, same trace: byte-identical, in one process and across processes with
different hash seeds (set iteration order must never leak into a run)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from robot_agent.sim.runner import SimConfig, run_sim
from services.protocol.mission import load_mission
from services.protocol.trace import dumps

ROOT = Path(__file__).resolve().parent.parent
MISSION = ROOT / "missions" / "construction-9.json"
CONFIG = SimConfig(seed=11, loss=0.4, kills=(("r6", 30),), malfunctions=(("r4", 20),))

SCRIPT = """
import sys
from robot_agent.sim.runner import SimConfig, run_sim
from services.protocol.mission import load_mission
from services.protocol.trace import dumps
spec = load_mission(sys.argv[1]).to_spec()
cfg = SimConfig(seed=11, loss=0.4, kills=(("r6", 30),), malfunctions=(("r4", 20),))
sys.stdout.write(dumps(run_sim(spec, cfg).trace))
"""


def test_same_seed_same_bytes_in_process() -> None:
    spec = load_mission(MISSION).to_spec()
    a = dumps(run_sim(spec, CONFIG).trace)
    b = dumps(run_sim(spec, CONFIG).trace)
    assert a == b
    assert len(a) > 10_000


def test_different_seed_different_trace() -> None:
    spec = load_mission(MISSION).to_spec()
    a = dumps(run_sim(spec, CONFIG).trace)
    other = SimConfig(seed=12, loss=0.4, kills=CONFIG.kills, malfunctions=CONFIG.malfunctions)
    assert dumps(run_sim(spec, other).trace) != a


def test_same_seed_same_bytes_across_hash_seeds() -> None:
    outputs = []
    for hash_seed in ("1", "4242"):
        env = {**os.environ, "PYTHONHASHSEED": hash_seed}
        proc = subprocess.run(
            [sys.executable, "-c", SCRIPT, str(MISSION)],
            cwd=ROOT,
            env=env,
            capture_output=True,
            text=True,
            timeout=120,
            check=True,
        )
        outputs.append(proc.stdout)
    spec = load_mission(MISSION).to_spec()
    here = dumps(run_sim(spec, CONFIG).trace)
    assert outputs[0] == outputs[1] == here
