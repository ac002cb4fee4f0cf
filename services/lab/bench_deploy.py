"""Deployment benchmarks: real processes on a real Zenoh router (services/devtools/testbed.py).

- `speed`: one mission deployed at 0% loss; wall time from start to completion, against
  the simulator's steps for the same mission, seed and strategy (`--strategy`, default
  plan; the deployment gets it as the mission's `params.strategy`) times the tick.
- `latency`: coordination-message latency between two processes on loopback: a real
  Status payload published by one process, decoded by another (the agents' code path:
  reliable publisher, callback that only enqueues, drain, wire decode) and echoed back.
  One-way latency = round trip / 2. Agents read their inbox once per tick, so in a
  running mission a message also waits up to one tick for the receiver's next step.
  `--compare-tls`: a TLS fabric and a TCP fabric at once, the messages alternating
  between them, and the ratio TLS/TCP of p50 and p99 (only a ratio measured in one run
  means anything on a shared machine).
- The fabric is TLS by default (as deployed); `--transport tcp` runs it in cleartext;
  `ticks --compare-tls` runs the team on TCP, then on TLS, with the ratio of CPU per
  agent-tick.
- `ticks`: N agents (default 30) on one machine run a generated mission; the tick overrun
  rate is overrun ticks / ticks over all agents (a tick overruns when it starts more than
  half a tick late or a step is skipped); beside it each agent's CPU time per tick (its
  process's user + system time, all threads, from /proc, over the run after its first
  quarter) and each agent's resident memory at the end.
- `cost`: an agent's CPU per tick on construction-9 beside the simulator's per robot-step,
  and a cProfile of the loop's stages (services/lab/bench_agent.py).
- A deployment that cannot start (an agent that never came up or never acknowledged)
  is one line on stderr and exit 1, no traceback.

Numbers go to stdout as JSON; nothing here is a test (the machines are shared and noisy).
"""

from __future__ import annotations

import argparse
import json
import queue
import random
import statistics
import struct
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import psutil
import zenoh

from robot_agent.core.messages import Status
from robot_agent.core.model import DEFAULT_STRATEGY, STRATEGIES
from robot_agent.core.strategy import planner_factory
from robot_agent.sim.runner import SimConfig, run_sim
from services.devtools.testbed import ROOT, DistributionFailed, Testbed, Watch, wait_for
from services.lab.bench_agent import agent_cpu, bench_cost, rss_mib
from services.lab.validator import validate
from services.protocol import keys
from services.protocol.deploy_trace import merge
from services.protocol.fabric import Publishers
from services.protocol.mission import parse_mission
from services.protocol.wire import encode_message


def bench_speed(
    mission_path: Path, tick: float, seed: int, strategy: str = DEFAULT_STRATEGY
) -> dict[str, Any]:
    mission = json.loads(mission_path.read_text())
    mission["params"] = {**mission.get("params", {}), "strategy": strategy}
    spec = parse_mission(mission).to_spec()
    planner = planner_factory(strategy, spec.team, spec.tasks)
    sim = run_sim(spec, SimConfig(seed=seed, loss=0.0), planner=planner)
    with tempfile.TemporaryDirectory() as tmp:
        bed = Testbed(Path(tmp))
        try:
            bed.start_team(spec)
            watch = Watch(bed.zsession)
            try:
                start_at = bed.distribute_and_start(mission, spec, "bench-speed", tick, seed)
                wait_for("mission completion", watch.completed, sim.steps * tick * 4 + 60)
                wall = time.time() - start_at
                assert watch.world is not None
                world_steps = watch.world.step + 1
                overruns = sum(s.tick_overruns for s in watch.robots.values())
                ticks = sum(s.ticks for s in watch.robots.values())
            finally:
                watch.close()
            violations = validate(spec, merge(spec, bed.data / "traces" / "bench-speed"))
        finally:
            bed.close()
    return {
        "mission": spec.name,
        "strategy": strategy,
        "tick_s": tick,
        "sim_steps": sim.steps,
        "sim_steps_x_tick_s": round(sim.steps * tick, 2),
        "deployed_steps": world_steps,
        "wall_s": round(wall, 2),
        "ratio": round(wall / (sim.steps * tick), 3),
        "tick_overrun_rate": round(overruns / max(ticks, 1), 4),
        "violations": [str(v) for v in violations],
    }


# The echo peer: the same subscribe/decode path as an agent, on keys.coord("bench", ...).
ECHO = """
import queue, sys, zenoh
from services.protocol.fabric import Publishers, session_config
from services.protocol.wire import decode_message
endpoint = sys.argv[1]
q = queue.SimpleQueue()
with zenoh.open(session_config("client", endpoint)) as s:
    pubs = Publishers(s)
    sub = s.declare_subscriber("mrcf/coord/bench/a/b", lambda x: q.put(x.payload.to_bytes()))
    print("ready", flush=True)
    while True:
        data = q.get()
        if data == b"stop":
            break
        decode_message(data[8:])  # the agents' decode path
        pubs.put("mrcf/coord/bench/b/a", data)
    sub.undeclare()
    pubs.close()
"""


class _EchoPair:
    """This process (robot `a`) and an echo peer (`b`) on a testbed of their own."""

    def __init__(self, tmp: Path, auth: bool, transport: str) -> None:
        self.bed = Testbed(tmp, principals=["a", "b"] if auth else None, transport=transport)
        self.me: zenoh.Session | None = None
        self.pubs: Publishers | None = None
        self.sub: Any = None
        try:
            self.me = zenoh.open(self.bed.config("a"))
            env = self.bed.env_of("b")
            self.echo = self.bed.procs.start("echo", "-c", ECHO, self.bed.endpoint, env=env)
            wait_for("the echo process", lambda: "ready" in self.bed.procs.log("echo"), 30)
            self.got: queue.SimpleQueue[tuple[float, bytes]] = queue.SimpleQueue()
            self.sub = self.me.declare_subscriber(
                keys.coord("bench", "b", "a"),
                lambda s: self.got.put((time.perf_counter(), s.payload.to_bytes())),
            )
            self.pubs = Publishers(self.me)
        except BaseException:
            self.close()
            raise

    def round_trip(self, body: bytes) -> float:
        assert self.pubs is not None
        t0 = time.perf_counter()
        self.pubs.put(keys.coord("bench", "a", "b"), struct.pack("d", t0) + body)
        while True:
            t1, data = self.got.get(timeout=5)
            if struct.unpack("d", data[:8])[0] == t0:
                return t1 - t0

    def close(self) -> None:
        try:
            if self.pubs is not None:
                self.pubs.put(keys.coord("bench", "a", "b"), b"stop")
                self.echo.wait(timeout=10)
                self.pubs.close()
            if self.sub is not None:
                self.sub.undeclare()
        finally:
            if self.me is not None:
                self.me.close()
            self.bed.close()


def _status_body() -> bytes:
    status = Status(
        "a", "leader", "push_a1", "a", 12.5, True, True, (10.0, 20.0),
        frozenset({"find_a", "find_b"}), frozenset({"find_a", "find_b", "push_a1"}),
        3, ("a", "b", "c"), 14.0, (),
    )  # fmt: skip
    return encode_message(status)


def _latency_summary(rtts: list[float]) -> dict[str, Any]:
    one_way = sorted(r / 2 * 1e3 for r in rtts)
    q = statistics.quantiles(one_way, n=100)
    return {
        "one_way_ms": {
            "p50": round(q[49], 3),
            "p99": round(q[98], 3),
            "max": round(one_way[-1], 3),
        },
        "round_trip_ms": {"p50": round(q[49] * 2, 3), "p99": round(q[98] * 2, 3)},
    }


def bench_latency(
    n: int, rate_hz: float, auth: bool = False, transports: tuple[str, ...] = ("tls",)
) -> dict[str, Any]:
    """Round trips between this process (speaking as robot `a`) and an echo peer (`b`);
    with `auth`, both authenticated at a router enforcing the access control (on TLS with
    their certificates too). With several `transports`, one testbed each, all at once, the
    messages alternating between them, so that the machine's noise falls on each alike;
    `ratio` is each quantile of the first transport over the second's."""
    body = _status_body()
    rtts: dict[str, list[float]] = {t: [] for t in transports}
    with tempfile.TemporaryDirectory() as tmp:
        pairs: dict[str, _EchoPair] = {}
        try:
            for t in transports:
                pairs[t] = _EchoPair(Path(tmp) / t, auth, t)
            warmup = 50
            for i in range(n + warmup):
                t0 = time.perf_counter()
                order = transports if i % 2 == 0 else transports[::-1]
                for t in order:
                    rtt = pairs[t].round_trip(body)
                    if i >= warmup:
                        rtts[t].append(rtt)
                time.sleep(max(0.0, len(order) / rate_hz - (time.perf_counter() - t0)))
        finally:
            for pair in pairs.values():
                pair.close()
    result: dict[str, Any] = {
        "auth": auth,
        "messages": n,
        "payload_bytes": len(body),
    }
    if len(transports) == 1:
        return result | {"transport": transports[0]} | _latency_summary(rtts[transports[0]])
    summaries = {t: _latency_summary(rtts[t]) for t in transports}
    first, second = transports[:2]
    result |= {"transports": summaries}
    result["ratio"] = {"of": f"{first}/{second}", "measure": "one-way latency"} | {
        q: round(
            summaries[first]["one_way_ms"][q] / max(summaries[second]["one_way_ms"][q], 1e-9), 3
        )
        for q in ("p50", "p99")
    }
    return result


def generated_mission(robots: int, tasks: int, seed: int, side: float = 100.0) -> dict[str, Any]:
    """A flat-ish mission for N robots: three layers of push tasks needing 1 to 3 robots.

    A task of the second or third layer depends on 0 to 2 tasks of the layer before
    (bounded fan-in: the mission's size grows linearly with its number of tasks). Start
    poses and task sites are uniform over a `side` x `side` field."""
    rng = random.Random(f"bench-ticks:{seed}")
    team = [
        {
            "id": f"r{i + 1}",
            "capabilities": ["push"] + (["heavy"] if i % 3 == 0 else []),
            "speed": rng.choice([0.8, 1.0, 1.5]),
            "start": [round(rng.uniform(0, side), 1), round(rng.uniform(0, side), 1)],
        }
        for i in range(robots)
    ]
    out = []
    for i in range(tasks):
        layer = i * 3 // tasks
        prev = [j for j in range(i) if j * 3 // tasks == layer - 1] if layer else []
        deps = [f"t{j}" for j in sorted(rng.sample(prev, min(len(prev), rng.choice([0, 1, 2]))))]
        out.append(
            {
                "id": f"t{i}",
                "kind": "push",
                "reqcap": ["push"],
                "reqno": rng.choice([1, 1, 2, 2, 3]),
                "location": [round(rng.uniform(0, side), 1), round(rng.uniform(0, side), 1)],
                "work": rng.randint(4, 10),
                "hard_deps": deps,
            }
        )
    return {"name": f"generated-{robots}x{tasks}", "tasks": out, "team": team}


def _progress(op: str, done: int, total: int) -> None:
    if done == total or done % 10 == 0:
        print(f"{op}: {done} of {total} acknowledged", file=sys.stderr, flush=True)


WINDOW_SKIP_S = 2.0  # `bench_ticks`: the start-up left out of the CPU window, at most


def bench_ticks(
    robots: int,
    tasks: int,
    tick: float,
    seconds: float,
    auth: bool = False,
    strategy: str = DEFAULT_STRATEGY,
    transport: str = "tls",
) -> dict[str, Any]:
    """Tick overruns over the whole run; CPU per agent-tick and RSS over a window that
    leaves out the start-up (the first quarter, at most WINDOW_SKIP_S: a large team may
    finish its tasks within seconds) and ends when the mission does: mid-mission."""
    mission = generated_mission(robots, tasks, seed=1)
    mission["params"] = {"strategy": strategy}  # the agents plan with the mission's
    spec = parse_mission(mission).to_spec()
    with tempfile.TemporaryDirectory() as tmp:
        principals = [r.id for r in spec.team] if auth else None
        bed = Testbed(Path(tmp), principals=principals, transport=transport)
        try:
            bed.start_team(spec, timeout=180)
            procs = {r.id: psutil.Process(bed.procs.procs[r.id].pid) for r in spec.team}
            watch = Watch(bed.zsession)
            try:
                start_at = bed.distribute_and_start(
                    mission, spec, "bench-ticks", tick, progress=_progress
                )
                deadline = start_at + seconds
                window_at = start_at + min(seconds / 4, WINDOW_SKIP_S)
                while time.time() < window_at and not watch.completed():
                    time.sleep(0.2)
                watch.pump()
                ticks0 = {r: s.ticks for r, s in watch.robots.items()}
                cpu0 = agent_cpu(procs)
                while time.time() < deadline and not watch.completed():
                    time.sleep(0.2)
                watch.pump()
                cpu1 = agent_cpu(procs)
                rss = rss_mib(procs)
                states = dict(watch.robots)
                world = watch.world
            finally:
                watch.close()
        finally:
            bed.close()
    ticks = sum(s.ticks for s in states.values())
    agent_ticks = max(ticks, 1)
    overruns = sum(s.tick_overruns for s in states.values())
    worst = max(states.values(), key=lambda s: s.tick_overruns / max(s.ticks, 1), default=None)
    both = [r for r in cpu1 if r in cpu0 and r in ticks0 and r in states]
    window_ticks = sum(states[r].ticks - ticks0[r] for r in both)
    window_cpu = sum(cpu1[r][0] - cpu0[r][0] for r in both)
    return {
        "auth": auth,
        "transport": transport,
        "strategy": strategy,
        "robots": robots,
        "tasks": tasks,
        "tick_s": tick,
        "seconds": seconds,
        "agents_reporting": len(states),
        "ticks": ticks,
        "overruns": overruns,
        "tick_overrun_rate": round(overruns / max(ticks, 1), 4),
        "worst_agent": (
            {"robot": worst.robot, "rate": round(worst.tick_overruns / max(worst.ticks, 1), 4)}
            if worst
            else None
        ),
        "tasks_achieved": len(world.achieved) if world else 0,
        # each agent process's CPU time (all its threads) over the window, per tick
        "cpu_ms_per_agent_tick": (
            round(1000 * window_cpu / window_ticks, 3) if window_ticks else None
        ),
        "window_agent_ticks": window_ticks,
        "rss_mib_per_agent": rss,
        # coordination messages an agent took in per tick; of them, a large team's task
        # broadcasts (by region), and those its core then left out as not near it
        "received_per_agent_tick": round(sum(s.received for s in states.values()) / agent_ticks, 2),
        # and the coordination messages it sent (a Status to k peers is k; a task
        # broadcast to k regions is one, put k times)
        "sent_per_agent_tick": round(sum(s.sent for s in states.values()) / agent_ticks, 2),
        "region_received_per_agent_tick": round(
            sum(s.region_received for s in states.values()) / agent_ticks, 2
        ),
        "ignored_per_agent_tick": round(sum(s.ignored for s in states.values()) / agent_ticks, 2),
    }


def compare_ticks(
    robots: int, tasks: int, tick: float, seconds: float, auth: bool, strategy: str
) -> dict[str, Any]:
    """`bench_ticks` on TCP, then on TLS (one after the other: two teams at once would load
    the machine twice); `ratio` is TLS's CPU per agent-tick over TCP's."""
    runs = {
        t: bench_ticks(robots, tasks, tick, seconds, auth, strategy, transport=t)
        for t in ("tcp", "tls")
    }
    cpu = {t: r["cpu_ms_per_agent_tick"] for t, r in runs.items()}
    ratio = round(cpu["tls"] / cpu["tcp"], 3) if cpu["tls"] and cpu["tcp"] else None
    return {
        "transports": runs,
        "ratio": {"of": "tls/tcp", "measure": "cpu_ms_per_agent_tick", "value": ratio},
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="mrcf bench deploy", description=(__doc__ or "").splitlines()[0]
    )
    sub = p.add_subparsers(dest="what", required=True)
    s = sub.add_parser("speed")
    s.add_argument("--mission", default=str(ROOT / "missions" / "construction-9.json"))
    s.add_argument("--tick", type=float, default=0.1)
    s.add_argument("--seed", type=int, default=1)
    s.add_argument("--strategy", choices=STRATEGIES, default=DEFAULT_STRATEGY)
    lat = sub.add_parser("latency")
    lat.add_argument("--messages", type=int, default=2000)
    lat.add_argument("--rate", type=float, default=200.0, help="messages per second")
    t = sub.add_parser("ticks")
    t.add_argument("--robots", type=int, default=30)
    t.add_argument("--tasks", type=int, default=60)
    t.add_argument("--tick", type=float, default=0.1)
    t.add_argument("--seconds", type=float, default=40.0)
    t.add_argument("--strategy", choices=STRATEGIES, default=DEFAULT_STRATEGY)
    c = sub.add_parser("cost", help="an agent's CPU per tick and its stages, beside the core")
    c.add_argument("--mission", default=str(ROOT / "missions" / "construction-9.json"))
    c.add_argument("--strategy", choices=STRATEGIES, default=DEFAULT_STRATEGY)
    c.add_argument("--tick", type=float, default=0.1)
    c.add_argument("--skip", type=float, default=2.0, help="seconds left out at the start")
    c.add_argument("--no-profile", action="store_true", help="only the plain run")
    sub.add_parser("auth", help="what a stranger and a misbehaving robot get on the fabric")
    for cmd in (lat, t):
        cmd.add_argument(
            "--auth",
            action="store_true",
            help="authenticated sessions at a router enforcing the access control",
        )
        how = cmd.add_mutually_exclusive_group()
        how.add_argument(
            "--transport",
            choices=("tls", "tcp"),
            default="tls",
            help="the fabric's links: TLS (the default, as deployed) or cleartext TCP",
        )
        how.add_argument(
            "--compare-tls",
            action="store_true",
            help="TLS and TCP in one run, and the ratio TLS/TCP (latency: both fabrics at "
            "once, messages alternating; ticks: one run each)",
        )
    args = p.parse_args(argv)
    if args.what == "auth":
        from services.lab import bench_auth

        return bench_auth.main()
    try:
        if args.what == "cost":
            result = bench_cost(
                Path(args.mission), args.strategy, args.tick, args.skip, profile=not args.no_profile
            )
        elif args.what == "speed":
            result = bench_speed(Path(args.mission), args.tick, args.seed, args.strategy)
        elif args.what == "latency":
            transports = ("tls", "tcp") if args.compare_tls else (args.transport,)
            result = bench_latency(args.messages, args.rate, args.auth, transports)
        elif args.compare_tls:
            result = compare_ticks(
                args.robots, args.tasks, args.tick, args.seconds, args.auth, args.strategy
            )
        else:
            result = bench_ticks(
                args.robots,
                args.tasks,
                args.tick,
                args.seconds,
                args.auth,
                args.strategy,
                transport=args.transport,
            )
    except (DistributionFailed, AssertionError) as exc:  # AssertionError: a wait_for timed out
        print(f"mrcf bench deploy {args.what}: could not start: {exc}", file=sys.stderr)
        return 1
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
