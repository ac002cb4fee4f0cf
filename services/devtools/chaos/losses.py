"""What a user would lose: `lost_items` compares the traces the sources wrote (jsonl) with
the commander's event log and the robots' processes; `unrecorded` compares them with the
recorder's copy."""

from __future__ import annotations

import json
import shutil
from collections import Counter
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any


def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    out: list[dict[str, Any]] = []
    for line in path.read_text(errors="replace").splitlines():
        try:
            e = json.loads(line)
        except ValueError:
            continue  # empty, or cut short by a SIGKILL
        if isinstance(e, dict):
            out.append(e)
    return out


def world_events(trace_dir: Path) -> list[dict[str, Any]]:
    """The events of the world's half of the trace in `trace_dir` (world.jsonl)."""
    return _read_jsonl(trace_dir / "world.jsonl")


def held_dead(world: Iterable[Mapping[str, Any]]) -> dict[str, Mapping[str, Any]]:
    """The robots the world holds dead at the end of `world` (its events), each with the
    `kill` that took it. A robot taken for dead (paused past its lease) and back has a
    `revive` after its last `kill`: the world took it back as a fresh member."""
    last_kill: dict[str, Mapping[str, Any]] = {}
    for e in world:
        rid = str(e.get("robot"))
        if e.get("ev") == "kill":
            last_kill[rid] = e
        elif e.get("ev") == "revive":
            last_kill.pop(rid, None)
    return last_kill


def lost_items(
    trace_dir: Path,
    events: Sequence[Mapping[str, Any]] | None,
    robots: Sequence[str],
    killed: Iterable[str],
    processes: Mapping[str, Mapping[str, Any]],
) -> list[dict[str, Any]]:
    """What a user would lose (see the rules in services/devtools/chaos/__init__.py): `events` is
    the commander's event log (None: unreadable), `processes` the robots' entries of
    launcher.json."""
    killed = set(killed)
    out: list[dict[str, Any]] = []
    world = world_events(trace_dir)
    if events is None:
        out.append({"kind": "event_log", "detail": "the commander's event log could not be read"})
    else:
        logged: Counter[tuple[str, str]] = Counter()
        achieved_logged: set[str] = set()
        kills_logged: set[str] = set()
        for e in events:
            raw = e.get("data")
            data: Mapping[str, Any] = raw if isinstance(raw, dict) else {}
            source, kind = str(data.get("source", "")), str(e.get("kind", ""))
            logged[(source, kind)] += 1
            if source == "world" and kind == "achieved":
                achieved_logged.add(str(data.get("task")))
            if source == "world" and kind == "kill":
                kills_logged.add(str(data.get("robot")))
        for e in world:
            if e.get("ev") == "achieved" and str(e.get("task")) not in achieved_logged:
                out.append(
                    {
                        "kind": "achieved_event",
                        "task": e.get("task"),
                        "detail": f"{e.get('task')}: achieved by the world at step"
                        f" {e.get('step')}, missing from the commander's event log",
                    }
                )
            if e.get("ev") == "kill" and str(e.get("robot")) not in kills_logged:
                out.append(
                    {
                        "kind": "kill_event",
                        "robot": e.get("robot"),
                        "detail": f"{e.get('robot')}: seen dead by the world at step"
                        f" {e.get('step')}, missing from the commander's event log",
                    }
                )
        if any(e.get("ev") == "end" for e in world) and not logged[("world", "end")]:
            out.append({"kind": "end_event", "detail": "the commander's event log lacks the end"})
        sources = [("world", "work", sum(1 for e in world if e.get("ev") == "work"))]
        for rid in robots:
            trace = _read_jsonl(trace_dir / f"{rid}.jsonl")
            for ev in ("role", "warning"):
                sources.append((rid, ev, sum(1 for e in trace if e.get("ev") == ev)))
        for source, ev, n in sources:
            missing = n - logged[(source, ev)]
            if missing > 0:
                out.append(
                    {
                        "kind": "events",
                        "source": source,
                        "ev": ev,
                        "missing": missing,
                        "of": n,
                        "detail": f"{missing} of {n} {ev} events of {source} missing"
                        " from the commander's event log",
                    }
                )
    for rid, e in sorted(held_dead(world).items()):
        if rid not in killed:
            out.append(
                {
                    "kind": "robot",
                    "robot": rid,
                    "detail": f"{rid}: marked dead by the world at step {e.get('step')},"
                    " never killed, never back",
                }
            )
    for rid in robots:
        proc = processes.get(rid, {})
        if rid not in killed and proc and proc.get("state") not in ("running", None):
            out.append(
                {
                    "kind": "robot_process",
                    "robot": rid,
                    "detail": f"{rid}: its process is {proc.get('state')} (exit code"
                    f" {proc.get('returncode')}), never killed",
                }
            )
    return out


def gather_own_traces(own: Callable[[str], Path], sources: Iterable[str], out: Path) -> None:
    """Copy each source's own trace (`own(source)`: a robot's or the world's file on its
    own disk) into `out`, named as in a trace directory, for `lost_items`."""
    shutil.rmtree(out, ignore_errors=True)
    out.mkdir(parents=True)
    for source in sources:
        path = own(source)
        if path.exists():
            shutil.copyfile(path, out / path.name)


def copy_faults(
    own: Mapping[str, Sequence[Mapping[str, Any]]],
    copies: Mapping[str, Sequence[Mapping[str, Any]]],
    killed: Iterable[str],
) -> list[dict[str, Any]]:
    """Where a recorder's copy (`copies`, per source) fails its source's own trace (`own`,
    read first: sources go on writing): a copy must agree with it event by event (in
    order, nothing doubled) and hold all of it, unless the source was killed (what it
    wrote just before may never have been sent). The store-and-forward check of the fault
    campaign and of every end-to-end test."""
    killed = set(killed)
    out: list[dict[str, Any]] = []
    for source in sorted(own):
        mine, rec = list(own[source]), list(copies.get(source, ()))
        n = min(len(mine), len(rec))
        if rec[:n] != mine[:n]:
            detail = f"{source}: the recorder's copy is not what it wrote (order or doubles)"
            out.append({"kind": "recorder", "robot": source, "detail": detail})
        elif len(rec) < len(mine) and source not in killed:
            detail = f"{source}: the recorder holds {len(rec)} of its {len(mine)} events"
            out.append({"kind": "recorder", "robot": source, "detail": detail})
    return out


def unrecorded(own_dir: Path, recorded_dir: Path, killed: Iterable[str]) -> list[dict[str, Any]]:
    """`copy_faults` of the sources' own traces gathered in `own_dir` (before the
    recorder's copy was read) against the copies in `recorded_dir`."""
    own = {path.stem: _read_jsonl(path) for path in sorted(own_dir.glob("*.jsonl"))}
    copies = {source: _read_jsonl(recorded_dir / f"{source}.jsonl") for source in own}
    return copy_faults(own, copies, killed)
