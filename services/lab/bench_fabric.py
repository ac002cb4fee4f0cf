"""The fabric's floor under an agent's tick: what Zenoh alone costs for the samples an
agent sends and receives, with no coordination, no decoding and no world.

N processes (one per robot of the team) on a router in this process tick in step, as the
agents do (at each tick boundary of one time base), and each tick:
- publish one Status-sized payload to its broadcast key, which every peer receives (the
  small team's Status to everyone; a peer's own comes back to it, as the agents' do);
- publish one Effort-sized payload to a key of its own (the agents' Effort to the world;
  the router has no subscriber for it here), and one state-sized payload every
  STATE_EVERY ticks (the agents' RobotState);
- drain its subscription with `try_recv`, as `ChannelInbox` does.

Each process reports its CPU per tick (all its threads: `time.process_time`) and its main
thread's (`time.thread_time`) over the run after its first second. Compare these with
the agents' CPU per tick in the same run (`mrcf bench deploy cost`): the difference is
what the agent's own work costs above the fabric.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import time
from typing import Any

import zenoh

from services.devtools.testbed import ROOT, free_port
from services.protocol.fabric import session_config

STATUS_BYTES = 340
EFFORT_BYTES = 200
STATE_BYTES = 700
STATE_EVERY = 3  # robot_agent/agent.py: RobotState every 3rd tick
WARMUP_S = 1.0


def _peer(index: int, endpoint: str, seconds: float, tick: float) -> None:
    session = zenoh.open(session_config("client", endpoint, credentials=None))
    try:
        sub = session.declare_subscriber("floor/all/*", zenoh.handlers.FifoChannel(16384))
        pubs = [
            session.declare_publisher(
                key,
                reliability=zenoh.Reliability.RELIABLE,
                congestion_control=zenoh.CongestionControl.BLOCK,
                express=True,
            )
            for key in (f"floor/all/{index}", f"floor/effort/{index}", f"floor/state/{index}")
        ]
        payloads = (b"s" * STATUS_BYTES, b"e" * EFFORT_BYTES, b"t" * STATE_BYTES)
        print("ready", flush=True)
        start_at = float(sys.stdin.readline())  # once every process is ready
        last = -1
        ticks = received = 0
        cpu0 = main0 = None
        steps = round(seconds / tick)
        while last < steps:
            step = int((time.time() - start_at) // tick)
            if step <= last:
                time.sleep(max(0.0, start_at + (last + 1) * tick - time.time()))
                continue
            last = step
            while (sample := sub.try_recv()) is not None:
                sample.payload.to_bytes()
                received += 1
            if step < 0:
                continue
            if cpu0 is None and step * tick >= WARMUP_S:
                cpu0, main0, ticks, received = time.process_time(), time.thread_time(), 0, 0
            pubs[0].put(payloads[0])
            pubs[1].put(payloads[1])
            if step % STATE_EVERY == 0:
                pubs[2].put(payloads[2])
            ticks += 1
        assert cpu0 is not None and main0 is not None
        print(
            json.dumps(
                {
                    "cpu_ms_per_tick": 1000 * (time.process_time() - cpu0) / max(ticks, 1),
                    "main_ms_per_tick": 1000 * (time.thread_time() - main0) / max(ticks, 1),
                    "received_per_tick": received / max(ticks, 1),
                }
            ),
            flush=True,
        )
        sub.undeclare()
        for p in pubs:
            p.undeclare()
    finally:
        session.close()


def fabric_floor(robots: int, seconds: float = 8.0, tick: float = 0.1) -> dict[str, Any]:
    """The floor for a team of `robots` (medians over the processes)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    router = zenoh.open(session_config("router", endpoint))
    procs: list[subprocess.Popen[str]] = []
    try:
        args = [str(seconds + WARMUP_S), str(tick)]
        for i in range(robots):
            cmd = [sys.executable, "-m", "services.lab.bench_fabric", str(i), endpoint, *args]
            procs.append(
                subprocess.Popen(
                    cmd, cwd=ROOT, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
                )
            )
        for p in procs:
            assert p.stdout is not None
            if p.stdout.readline().strip() != "ready":
                raise RuntimeError("a floor process did not start")
        start_at = time.time() + 0.5  # its subscription known to the router by then
        for p in procs:
            assert p.stdin is not None
            p.stdin.write(f"{start_at}\n")
            p.stdin.close()
        rows = []
        for p in procs:
            assert p.stdout is not None
            out = p.stdout.read()
            p.wait(timeout=seconds + 60)
            if p.returncode != 0 or not out.strip():
                raise RuntimeError(f"a floor process failed (exit {p.returncode})")
            rows.append(json.loads(out.strip().splitlines()[-1]))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait()
        router.close()
    return {
        "processes": robots,
        "cpu_ms_per_tick": round(statistics.median(r["cpu_ms_per_tick"] for r in rows), 3),
        "main_thread_ms_per_tick": round(statistics.median(r["main_ms_per_tick"] for r in rows), 3),
        "received_per_tick": round(statistics.median(r["received_per_tick"] for r in rows), 1),
        "sent_per_tick": round(2 + 1 / STATE_EVERY, 2),
    }


if __name__ == "__main__":
    _peer(int(sys.argv[1]), sys.argv[2], float(sys.argv[3]), float(sys.argv[4]))
