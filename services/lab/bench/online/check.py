"""The mission semantics, checked on what a system executed: the one check applied alike
to the central planner's and the dispatcher's logs (`world.World`) and, besides the trace
validator, to mrcf's traces.

Rules (each problem is one line naming the step, task and robots):
- release: no work on a task before its release step.
- hard dependency: a task progresses only at a step after each hard dependency's
  achievement.
- capability and reqno: a step of progress has at least reqno counted robots, each
  holding the task's reqcap.
- exclusivity: a robot executes at most one task in a step.
- team: a robot executes only while it takes part (from the start or its join, until it
  left).
- achievement: a task is achieved once, at the step its progress reaches its work, and
  progress never goes past it.
"""

from __future__ import annotations

from collections.abc import Iterable

from robot_agent.core.model import RobotSpec, Task
from services.protocol.trace import Event


def check_log(
    tasks: Iterable[Task], robots: Iterable[RobotSpec], log: Iterable[Event]
) -> list[str]:
    """Why this executed log breaks the module rules (empty: it keeps them)."""
    by_id = {t.id: t for t in tasks}
    caps = {r.id: r.capabilities for r in robots}
    out: list[str] = []
    present: set[str] = set()
    achieved_at: dict[str, int] = {}
    progress: dict[str, int] = dict.fromkeys(by_id, 0)
    busy: dict[tuple[int, str], str] = {}
    for ev in log:
        kind, step = ev.get("ev"), int(ev.get("step", 0))
        if kind == "start":
            present |= {str(r) for r in ev.get("robots", ())}
        elif kind == "join":
            present.add(str(ev["robot"]))
        elif kind in ("retired", "kill"):
            present.discard(str(ev["robot"]))
        elif kind == "work":
            out += _work(ev, step, by_id, caps, present, achieved_at, progress, busy)
        elif kind == "achieved":
            tid = str(ev["task"])
            if tid in achieved_at:
                out.append(f"step {step}: task {tid} achieved twice")
            elif progress.get(tid, 0) < by_id[tid].work:
                out.append(f"step {step}: task {tid} achieved at progress {progress.get(tid)}")
            achieved_at[tid] = step
    return out


def _work(
    ev: Event,
    step: int,
    tasks: dict[str, Task],
    caps: dict[str, frozenset[str]],
    present: set[str],
    achieved_at: dict[str, int],
    progress: dict[str, int],
    busy: dict[tuple[int, str], str],
) -> list[str]:
    out: list[str] = []
    tid = str(ev["task"])
    task = tasks.get(tid)
    if task is None:
        return [f"step {step}: work on unknown task {tid}"]
    robots = [str(r) for r in ev["robots"]]
    for r in robots:
        if r not in present:
            out.append(f"step {step}: {r} executes {tid} but does not take part")
        other = busy.setdefault((step, r), tid)
        if other != tid:
            out.append(f"step {step}: {r} executes both {other} and {tid}")
    new = int(ev["progress"])
    if new == progress[tid]:
        return out
    if new != progress[tid] + 1 or new > task.work:
        out.append(f"step {step}: task {tid} progress {progress[tid]} -> {new}")
    progress[tid] = new
    if step < task.release:
        out.append(f"step {step}: task {tid} progresses before its release {task.release}")
    for d in task.hard_deps:
        if achieved_at.get(d, step) >= step:
            out.append(f"step {step}: task {tid} progresses before its hard dependency {d}")
    counted = [str(r) for r in ev["counted"] if task.reqcap <= caps.get(str(r), frozenset())]
    if len(counted) < task.reqno or not set(counted) <= set(robots):
        out.append(f"step {step}: task {tid} progresses with {counted}, needs {task.reqno}")
    if tid in achieved_at:
        out.append(f"step {step}: task {tid} progresses after its achievement")
    return out
