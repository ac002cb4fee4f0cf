"""`mrcf bench deploy cost`: what a deployed agent costs per tick, beside its core.

One mission (default construction-9, the plan strategy) runs twice on real processes
(services/devtools/testbed.py: a router, the world, one agent process per robot):

1. Plain: each agent's CPU time (user + system of its process, all threads, from /proc)
   over a window of the mission that leaves out its first `--skip` seconds (start-up and
   the first plans), divided by the ticks the agents took in that window; the main
   thread's share beside it (the rest is Zenoh's own threads); each agent's resident
   memory at the end; and the main thread's CPU by stage of the loop over the whole run
   (`MRCF_AGENT_STAGES`, robot_agent/stages.py: the thread's own CPU clock between
   marks, next to nothing added).
2. Profiled (`MRCF_AGENT_PROFILE`, robot_agent/__main__.py): every agent under cProfile;
   the cumulative time of each stage of the loop (STAGES), summed over the agents and
   divided by their ticks. cProfile slows Python calls down, so read the stages as
   shares of the profiled loop, and the plain run for the absolute cost.

In the same run the simulator runs the same mission, seed and strategy: its CPU time per
robot-step (the core of every robot and the world, no I/O) is the floor an agent's tick
can come down to. Numbers go to stdout as JSON; the machines are shared and noisy, so
compare the ratios of one run.
"""

from __future__ import annotations

import contextlib
import json
import pstats
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import psutil

from robot_agent.core.model import DEFAULT_STRATEGY
from robot_agent.core.strategy import planner_factory
from robot_agent.sim.runner import SimConfig, run_sim
from services.devtools.testbed import ROOT, Testbed, Watch, wait_for
from services.lab.bench_fabric import fabric_floor
from services.protocol.mission import parse_mission

MISSION = ROOT / "missions" / "construction-9.json"
MIB = 1024 * 1024

# (stage, the file the function is in, the function): cumulative times, so a stage
# includes what it calls; the stages do not overlap.
STAGES: tuple[tuple[str, str, str], ...] = (
    (
        "control plane in (world state, fault rules, liveliness)",
        "robot_agent/agent.py",
        "_handle_control_plane",
    ),
    ("coordination in (receive, decode, drop layer)", "robot_agent/agent.py", "_coordination_in"),
    ("core step", "robot_agent/core/robot.py", "step"),
    ("coordination out (encode, publish)", "robot_agent/agent.py", "_send"),
    ("region subscription updates", "robot_agent/hearing.py", "update"),
    ("effort to the world", "robot_agent/agent.py", "_publish_effort"),
    ("state publication", "robot_agent/agent.py", "_publish_state"),
    ("trace writing (events)", "robot_agent/agent.py", "_record"),
    ("presence (liveliness)", "services/protocol/presence.py", "poll"),
    ("connectivity check", "services/protocol/fabric.py", "connected"),
    ("announce", "robot_agent/agent.py", "_announce"),
    ("delayed sends", "robot_agent/agent.py", "_flush_delayed"),
)


def _cumulative(stats: pstats.Stats, path: str, func: str) -> float:
    raw: dict[Any, Any] = stats.stats  # type: ignore[attr-defined]
    return float(
        sum(v[3] for (file, _line, name), v in raw.items() if name == func and file.endswith(path))
    )


def stage_table(profiles: list[Path], ticks: int) -> dict[str, Any]:
    """Per stage, ms per agent-tick over the agents' profiles; the loop's busy time (the
    serve loop less its sleeps, Agent._idle, and the one-off mission intake)."""
    stats = pstats.Stats(*(str(p) for p in profiles))
    per_tick = 1000 / max(ticks, 1)
    stages = {
        name: round(_cumulative(stats, path, func) * per_tick, 4) for name, path, func in STAGES
    }
    serve = _cumulative(stats, "robot_agent/agent.py", "serve")
    idle = _cumulative(stats, "robot_agent/agent.py", "_idle")
    # Taking a mission (parsing it, the first plan) is done once, before the start.
    intake = _cumulative(stats, "robot_agent/agent.py", "_handle_queries")
    busy = (serve - idle - intake) * per_tick
    stages["other loop work"] = round(busy - sum(stages.values()), 4)
    return {
        "mission_intake_ms_per_agent": round(1000 * intake / max(len(profiles), 1), 1),
        "busy_ms_per_agent_tick": round(busy, 4),
        "stages_ms_per_agent_tick": stages,
    }


def agent_cpu(procs: dict[str, psutil.Process]) -> dict[str, tuple[float, float]]:
    """Each agent's (process CPU s, main thread CPU s) so far."""
    out: dict[str, tuple[float, float]] = {}
    for robot, proc in procs.items():
        with contextlib.suppress(psutil.Error):
            t = proc.cpu_times()
            main = next((th for th in proc.threads() if th.id == proc.pid), None)
            out[robot] = (
                t.user + t.system,
                main.user_time + main.system_time if main is not None else 0.0,
            )
    return out


def rss_mib(procs: dict[str, psutil.Process]) -> dict[str, float | None]:
    """The agents' resident memory now, MiB: median and max of RSS (which counts the
    shared libraries' pages in every process), and the median of USS (the pages only
    that process holds: what one more agent adds to the machine)."""
    rss: list[int] = []
    uss: list[int] = []
    for p in procs.values():
        with contextlib.suppress(psutil.Error):
            full = p.memory_full_info()
            rss.append(full.rss)
            uss.append(full.uss)
    rss.sort()
    return {
        "median": round(statistics.median(rss) / MIB, 1) if rss else None,
        "max": round(rss[-1] / MIB, 1) if rss else None,
        "uss_median": round(statistics.median(uss) / MIB, 1) if uss else None,
    }


def stage_clocks(files: list[Path]) -> dict[str, Any]:
    """The agents' StageClock files (robot_agent/stages.py): CPU ms per agent-tick by
    stage over the whole run; the mission intake (once, before the start) per agent."""
    totals: dict[str, float] = {}
    ticks = 0
    for f in files:
        body = json.loads(f.read_text())
        ticks += int(body["ticks"])
        for stage, sec in body["seconds"].items():
            totals[stage] = totals.get(stage, 0.0) + float(sec)
    intake = totals.pop("distribution queries (mission intake)", 0.0)
    per_tick = {k: round(1000 * v / max(ticks, 1), 4) for k, v in sorted(totals.items())}
    return {
        "agents": len(files),
        "mission_intake_ms_per_agent": round(1000 * intake / max(len(files), 1), 1),
        "main_thread_ms_per_agent_tick": round(sum(per_tick.values()), 4),
        "stages_ms_per_agent_tick": per_tick,
    }


def deployed_run(
    mission: dict[str, Any],
    tick: float,
    skip_s: float,
    profile_dir: Path | None = None,
    stages_dir: Path | None = None,
) -> dict[str, Any]:
    spec = parse_mission(mission).to_spec()
    env: dict[str, str] = {}
    if profile_dir is not None:
        env["MRCF_AGENT_PROFILE"] = str(profile_dir)
    if stages_dir is not None:
        env["MRCF_AGENT_STAGES"] = str(stages_dir)
    with tempfile.TemporaryDirectory() as tmp:
        bed = Testbed(Path(tmp), extra_env=env)
        try:
            bed.start_team(spec, timeout=120)
            procs = {r.id: psutil.Process(bed.procs.procs[r.id].pid) for r in spec.team}
            watch = Watch(bed.zsession)
            try:
                start_at = bed.distribute_and_start(mission, spec, "bench-cost", tick)
                wait_for("the window's start", lambda: time.time() >= start_at + skip_s, 60)
                watch.pump()
                ticks0 = {r: s.ticks for r, s in watch.robots.items()}
                cpu0 = agent_cpu(procs)
                wait_for("mission completion", watch.completed, 600)
                cpu1 = agent_cpu(procs)
                rss = rss_mib(procs)
                watch.pump()
                states = dict(watch.robots)
                steps = watch.world.step + 1 if watch.world is not None else 0
            finally:
                watch.close()
        finally:
            bed.close()  # SIGTERM: a profiled agent writes its profile as it stops
    both = [r for r in cpu1 if r in cpu0 and r in ticks0 and r in states]
    ticks = sum(states[r].ticks - ticks0[r] for r in both)
    proc_s = sum(cpu1[r][0] - cpu0[r][0] for r in both)
    main_s = sum(cpu1[r][1] - cpu0[r][1] for r in both)
    return {
        "steps": steps,
        "window_agent_ticks": ticks,
        "cpu_ms_per_agent_tick": round(1000 * proc_s / ticks, 3) if ticks else None,
        "main_thread_cpu_ms_per_agent_tick": round(1000 * main_s / ticks, 3) if ticks else None,
        "rss_mib_per_agent": rss,
        "overruns": sum(s.tick_overruns for s in states.values()),
        "all_ticks": sum(s.ticks for s in states.values()),
    }


def sim_cost(mission: dict[str, Any], strategy: str, seed: int) -> dict[str, Any]:
    spec = parse_mission(mission).to_spec()
    t0 = time.process_time()
    planner = planner_factory(strategy, spec.team, spec.tasks)
    result = run_sim(spec, SimConfig(seed=seed, record_trace=False), planner=planner)
    cpu = time.process_time() - t0
    robot_steps = result.steps * len(spec.team)
    return {
        "steps": result.steps,
        "cpu_ms_per_robot_step": round(1000 * cpu / robot_steps, 3),
    }


def bench_cost(
    mission_path: Path = MISSION,
    strategy: str = DEFAULT_STRATEGY,
    tick: float = 0.1,
    skip_s: float = 2.0,
    seed: int = 1,
    profile: bool = True,
) -> dict[str, Any]:
    mission = json.loads(Path(mission_path).read_text())
    mission["params"] = {**mission.get("params", {}), "strategy": strategy}
    out: dict[str, Any] = {"mission": mission.get("name"), "strategy": strategy, "tick_s": tick}
    out["sim"] = sim_cost(mission, strategy, seed)
    with tempfile.TemporaryDirectory() as sdir:
        out["deployed"] = deployed_run(mission, tick, skip_s, stages_dir=Path(sdir))
        out["deployed"]["stage_clocks"] = stage_clocks(sorted(Path(sdir).glob("*.json")))
    out["fabric_floor"] = fabric_floor(len(mission["team"]), tick=tick)
    cost = out["deployed"]["cpu_ms_per_agent_tick"]
    if cost is not None:
        out["agent_tick_over_sim_robot_step"] = round(cost / out["sim"]["cpu_ms_per_robot_step"], 2)
        floor = out["fabric_floor"]["cpu_ms_per_tick"]
        out["agent_tick_over_fabric_floor"] = round(cost / floor, 2)
    if profile:
        with tempfile.TemporaryDirectory() as pdir:
            run = deployed_run(mission, tick, 0.0, profile_dir=Path(pdir))
            profiles = sorted(Path(pdir).glob("*.prof"))
            table = stage_table(profiles, run["all_ticks"])
        out["profiled"] = {"agents_profiled": len(profiles), **table}
    return out
