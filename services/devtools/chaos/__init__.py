"""`mrcf chaos`: a seeded fault campaign against the real local deployment.

Each run starts a fresh deployment (`mrcf up --no-mission` on free ports with a data
directory of its own: services/devtools/testbed.py `start_deployment`; killed robots stay dead by
design, so every run starts clean), uploads the mission over REST with the run's seed,
applies the run's fault schedule, waits for a terminal mission state against a deadline,
reads what the commander kept, stops the deployment, then merges and validates the trace
(services/devtools/trace_check.py) and measures recovery and losses. A baseline run of the same
seed without faults gives the steps to compare with.

Rules:
- Seeds: run i of `--runs N --seed S` has seed S + i; the seed picks its schedule
  (`make_schedule`, a pure function: the same seed, robots, window and kinds give the
  same schedule) and is the mission's run seed (POST /api/v1/missions?seed=), for the
  faulted run and its baseline alike.
- Schedule: 2-4 faults (`--count`) of distinct kinds, at most one of each, so at most one
  robot is killed (construction-9 stays staffable), robot faults on distinct robots; times
  (`at_s`, seconds after the mission's step 0) are drawn in the window from 10% to 60% of
  the seed's simulated duration (the simulator's steps x tick, `expected_duration_s`), at
  least MIN_GAP_S apart when the window allows. Kinds:
  robot_kill (POST /faults {"type": "kill"}, else SIGKILL of the pid in launcher.json),
  robot_stop (SIGSTOP of the agent's process group, SIGCONT after a seeded 5-20 s; a
  schedule made by hand may name a role instead of a robot, `@leader`, `@member` or
  `@auctioneer`: the fault goes to the first robot holding it when due, waiting up to
  ROLE_WAIT_S for one),
  partition (one robot for 15 s), drop (every robot, rate 0.2-0.5, 10-20 s),
  delay (every robot, 50-300 ms, 10-20 s), and router_kill, world_kill, commander_kill,
  faults_kill (SIGKILL of the service's pid in launcher.json; the launcher restarts it).
- Nothing is retried and nothing is hidden: a fault that cannot be applied (no pid, the
  injector refused) keeps its `error`; a rule (partition, drop, delay) due while the
  injector is down (after a faults_kill) waits for it at most INJECTOR_WAIT_S and its
  `method` says how late it came, else it keeps the error; a robot_kill then SIGKILLs the
  pid and says so; a fault due after the mission ended is recorded as not applied. Every
  wait has a deadline; a run that hits one is recorded as not completed with the reason
  (which wait, the last state seen).
- A monitor samples every SAMPLE_S: GET /api/v1/missions/{id} (state, steps, achieved),
  each infrastructure service's pid (launcher.json) and whether it is up (commander: it
  answers; faults: GET /health; router: its port accepts; world: its process runs); in a
  run with a robot_stop, GET /api/v1/robots too (each robot's `alive` and `step`).
- Paused robots: a robot still stopped when the mission ends (its pause outlasts it) is
  SIGCONTed once the event log is read; the run then polls the monitor's samples until
  every paused robot is back, or BACK_WAIT_S after the last SIGCONT. Back (`back_at`):
  the commander lists it alive (its liveliness token) with a RobotState of a step at or
  after its SIGCONT's (a resumed agent publishes none while it holds for the world, nor
  while the world holds it dead), and the world does not hold it dead at the end of its
  trace (a `kill` with no `revive` after it). Each robot_stop's record gets
  `resumed_after_mission` (SIGCONTed at the mission's end, or after the world's `end`),
  `came_back`, `back_after_resume_s` (SIGCONT to the answer that showed it back) and
  `back` (how, or why not); one not back is a `robot` item of `lost`.
- recovery_s, per fault (and per kind in a run): seconds from the fault's end until the
  mission visibly progresses again. The end of a kill is the kill, of robot_stop the
  SIGCONT, of a rule its expiry. Infrastructure: the service is back (a new pid, up) and
  then the world step in GET /missions/{id} exceeds the last one seen before the kill.
  Robot faults and rules: a task is achieved after the fault's end (the achieved count
  exceeds the one at its end). A mission that completes counts as progress. None when
  the mission never progressed again ("not recovered") or ended during the fault.
- lost, what a user would lose, measured before the deployment stops: world events of
  world.jsonl (achieved per task, kill per robot, end; work by count) and agents' role
  and warning events of <robot>.jsonl missing from the commander's event log (GET
  /missions/{id}/events, read until nothing is missing or SETTLE_S passed); robots the
  world marked dead, and robot processes that exited, without being killed by the
  schedule; paused robots not back (above); fault rules still unexpired
  at a fault-injector kill that the restarted injector no longer lists; a mission the
  commander no longer knows (404); a `recorder` item for each source whose own trace
  (world.jsonl and <robot>.jsonl, on its own disk) the recorder's copy does not hold,
  event for event, once it has what the sources said they hold (`recorder` in the
  run's row: GET /missions/{id}/trace) - a robot the schedule killed may lack its last.
- Output: OUT/chaos.json {"runs": [{"seed", "faults", "completed", "violations",
  "steps", "recovery_s", "lost", "baseline_steps", ...}], "summary": {...}}, OUT/chaos.md
  (a table per run and the summary), each run's data in OUT/runs/<seed>-faults/ and
  OUT/runs/<seed>-baseline/ (logs, traces, the commander's store). Exit 0 when every run
  completed with no violation and nothing lost, 1 otherwise, 2 on bad usage.

Modules: schedule.py (the fault kinds, `Fault`, `make_schedule`), monitor.py (`Sample`,
`Monitor`, `recovery`), losses.py (`lost_items`), run.py (`Config`, one run), report.py
(`summarize`, chaos.md), campaign.py (`campaign`: every run, OUT/chaos.json and chaos.md).
"""

from __future__ import annotations

from services.devtools.chaos.campaign import campaign
from services.devtools.chaos.losses import lost_items
from services.devtools.chaos.monitor import (
    HTTP_S,
    SAMPLE_S,
    TERMINAL,
    Monitor,
    Sample,
    back_at,
    recovery,
)
from services.devtools.chaos.report import render_markdown, summarize, summary_lines
from services.devtools.chaos.run import (
    BACK_WAIT_S,
    INJECTOR_WAIT_S,
    READY_TIMEOUT_S,
    SETTLE_S,
    START_TIMEOUT_S,
    Config,
    say,
)
from services.devtools.chaos.schedule import (
    DELAY_MS,
    DROP_RATE,
    INFRA,
    KINDS,
    MIN_AT_S,
    MIN_GAP_S,
    PARTITION_S,
    ROBOT_KINDS,
    RULE_KINDS,
    RULE_S,
    STOP_S,
    WINDOW,
    Fault,
    expected_duration_s,
    make_schedule,
    parse_count,
    schedule_window,
)

__all__ = [
    "BACK_WAIT_S",
    "DELAY_MS",
    "DROP_RATE",
    "HTTP_S",
    "INFRA",
    "INJECTOR_WAIT_S",
    "KINDS",
    "MIN_AT_S",
    "MIN_GAP_S",
    "PARTITION_S",
    "READY_TIMEOUT_S",
    "ROBOT_KINDS",
    "RULE_KINDS",
    "RULE_S",
    "SAMPLE_S",
    "SETTLE_S",
    "START_TIMEOUT_S",
    "STOP_S",
    "TERMINAL",
    "WINDOW",
    "Config",
    "Fault",
    "Monitor",
    "Sample",
    "back_at",
    "campaign",
    "expected_duration_s",
    "lost_items",
    "make_schedule",
    "parse_count",
    "recovery",
    "render_markdown",
    "say",
    "schedule_window",
    "summarize",
    "summary_lines",
]
