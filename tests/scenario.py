"""Scenario scripts with golden transcripts (raft's datadriven tests, STYLE practice 9).

A script is a sequence of blocks separated by blank lines; each block is one command, a
line `----`, and the expected output (no blank lines). Lines starting with `#` between
blocks are comments. Run with MRCF_UPDATE_GOLDEN=1 to rewrite the expected outputs, then
review the diff.

Commands:
  mission PATH          mission file, relative to the repository root (first command)
  seed N | loss P | delay N
                        run settings, before the first run
  show KIND,KIND        event kinds printed by run commands
                        (default role,warning,achieved,kill,malfunction)
  run N                 run N steps and print the events that happened
  run-until-done MAX    run until the mission completes (or MAX steps)
  drop A->B             cut the link from A to B (B may be *), one way
  heal                  restore every cut link
  kill R | malfunction R
                        crash-stop R / make R's work stop counting, at the next step
  roles                 every live robot's role and task
  summary               completed, steps, active time, messages
  validate              the trace validator's verdict
"""

from __future__ import annotations

import os
from pathlib import Path

from robot_agent.sim.runner import SimConfig, Simulation
from services.lab.validator import format_violations, validate
from services.protocol.mission import load_mission
from services.protocol.trace import Event

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_SHOW = {"role", "warning", "achieved", "kill", "malfunction"}


def parse(text: str) -> list[tuple[list[str], str, list[str]]]:
    """Blocks of (comment lines before it, command, expected output lines)."""
    blocks: list[tuple[list[str], str, list[str]]] = []
    comments: list[str] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        line = lines[i]
        if not line.strip():
            i += 1
            continue
        if line.startswith("#"):
            comments.append(line)
            i += 1
            continue
        command = line.strip()
        i += 1
        if i >= len(lines) or lines[i].strip() != "----":
            raise ValueError(f"line {i}: expected ---- after command {command!r}")
        i += 1
        expected: list[str] = []
        while i < len(lines) and lines[i].strip():
            expected.append(lines[i])
            i += 1
        blocks.append((comments, command, expected))
        comments = []
    return blocks


def render(blocks: list[tuple[list[str], str, list[str]]]) -> str:
    out: list[str] = []
    for comments, command, output in blocks:
        out.extend(comments)
        out.append(command)
        out.append("----")
        out.extend(output)
        out.append("")
    return "\n".join(out)


def _fmt(e: Event) -> str:
    s, ev = e["step"], e["ev"]
    if ev == "role":
        return f"{s} {e['robot']} {e['op']} {e['role']} {e['task']}"
    if ev == "warning":
        return f"{s} {e['robot']} warn {e['precaution']} {e['task']}: {e['reason']}"
    if ev in ("kill", "malfunction"):
        return f"{s} {ev} {e['robot']}"
    if ev == "achieved":
        return f"{s} achieved {e['task']}"
    if ev == "work":
        return f"{s} work {e['task']} robots={','.join(e['robots'])} progress={e['progress']}"
    return f"{s} {ev}"


class Scenario:
    def __init__(self) -> None:
        self.mission_path: str | None = None
        self.seed, self.loss, self.delay = 0, 0.0, 1
        self.show = set(DEFAULT_SHOW)
        self.sim: Simulation | None = None
        self.printed = 0

    def _sim(self) -> Simulation:
        if self.sim is None:
            if self.mission_path is None:
                raise ValueError("the first command must be `mission PATH`")
            spec = load_mission(ROOT / self.mission_path).to_spec()
            cfg = SimConfig(seed=self.seed, loss=self.loss, delay=self.delay)
            self.sim = Simulation(spec, cfg)
        return self.sim

    def _new_events(self) -> list[str]:
        sim = self._sim()
        fresh = sim.trace[self.printed :]
        self.printed = len(sim.trace)
        return [_fmt(e) for e in fresh if e["ev"] in self.show]

    def execute(self, command: str) -> list[str]:
        name, _, arg = command.partition(" ")
        arg = arg.strip()
        if name == "mission":
            self.mission_path = arg
            spec = load_mission(ROOT / arg).to_spec()
            return [f"{spec.name}: {len(spec.team)} robots, {len(spec.tasks)} tasks"]
        if name in ("seed", "delay"):
            setattr(self, name, int(arg))
            return [f"{name} {arg}"]
        if name == "loss":
            self.loss = float(arg)
            return [f"loss {self.loss}"]
        if name == "show":
            self.show = set(arg.split(","))
            return [f"showing {','.join(sorted(self.show))}"]
        sim = self._sim()
        if name == "run":
            for _ in range(int(arg)):
                if sim.done:
                    break
                sim.step()
            return self._new_events() or ["(nothing)"]
        if name == "run-until-done":
            limit = sim.now + int(arg)
            while not sim.done and sim.now < limit:
                sim.step()
            lines = self._new_events()
            lines.append(f"done={sim.done} at step {sim.now}")
            return lines
        if name == "drop":
            src, _, dst = arg.partition("->")
            targets = [r for r in sim.order if r != src] if dst == "*" else [dst]
            for t in targets:
                sim.network.block(src, t)
            return [f"cut {src}->{dst}"]
        if name == "heal":
            sim.network.unblock_all()
            return ["all links restored"]
        if name == "kill":
            sim.kill_now(arg)
            return [f"{arg} will crash at step {sim.now}"]
        if name == "malfunction":
            sim.malfunction_now(arg)
            return [f"{arg} will malfunction at step {sim.now}"]
        if name == "roles":
            lines = []
            for rid in sim.order:
                if rid not in sim.alive:
                    lines.append(f"{rid} dead")
                    continue
                core = sim.cores[rid]
                role = core.role.value if core.role else "idle"
                health = "" if core.healthy else " (malfunctioning)"
                lines.append(f"{rid} {role} {core.task or '-'}{health}")
            return lines
        if name == "summary":
            return [
                f"completed={sim.done} step={sim.now} active_time={sim.active_time} "
                f"messages={sim.network.sent} dropped={sim.network.dropped}"
            ]
        if name == "validate":
            trace = [*sim.trace]
            if sim.done:
                trace.append(
                    {
                        "ev": "end",
                        "step": sim.now,
                        "completed": True,
                        "steps": sim.now,
                        "active_time": sim.active_time,
                        "messages": sim.network.sent,
                        "warnings": sum(sim.warnings.values()),
                    }
                )
                return format_violations(validate(sim.mission, trace)).splitlines()
            vs = [v for v in validate(sim.mission, trace) if v.rule != "complete"]
            return format_violations(vs).splitlines()
        raise ValueError(f"unknown command {command!r}")


def run_script(path: Path) -> tuple[str, str]:
    """(expected text, actual text) of a script; rewrites it under MRCF_UPDATE_GOLDEN=1."""
    text = path.read_text()
    blocks = parse(text)
    scenario = Scenario()
    actual = [(comments, cmd, scenario.execute(cmd)) for comments, cmd, _ in blocks]
    expected_text, actual_text = render(blocks), render(actual)
    if os.environ.get("MRCF_UPDATE_GOLDEN") == "1" and expected_text != actual_text:
        path.write_text(actual_text)
        return actual_text, actual_text
    return expected_text, actual_text
