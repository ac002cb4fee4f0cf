"""mrcf mission commander: mission upload and validation, reliable distribution, start/abort,
status, live event stream and dashboard. Run it with `python -m mission_commander`.

It is not in the coordination loop: the robots allocate and execute the mission among
themselves; the commander distributes the mission before the start and observes afterwards.
Killing or restarting it changes nothing for a running mission; a restarted commander
reloads its missions from MRCF_DATA_DIR/commander.sqlite and resumes observing.

REST (under /api/v1; mutating endpoints need `Authorization: Bearer $MRCF_API_TOKEN` when
the token is set):

- GET /health: {"status": "ok", "zenoh": bool, "robots_alive": n, "mission": id or null}.
- POST /missions[?seed=n]: a mission file. 202 {"id", "state": "distributing", "team",
  "seed"}; 422 with `loc`, `msg`, `type` per problem; 409 while another mission is active.
- GET /missions, GET /missions/{id}: state, tasks (state, leader, members, progress, work),
  steps, active_time, elapsed_s, warnings, messages, dropped; 404 for an unknown id.
- GET /missions/{id}/events[?after=seq]: the mission's persisted event log.
- POST /missions/{id}/abort: state aborted; Control(abort) to the world and every robot.
- GET /robots, GET /robots/{id}: alive, role, task, position, last_seen, healthy, counters.
- GET /coalitions: per task under execution, its leader, members and max_cost.
- GET /events: server-sent events, "snapshot" first, then "robot", "mission", "coalition",
  "event" and "warning" as they happen.
- GET / (outside /api/v1): the dashboard, a page fed by /api/v1/events.

What the commander expects of the other processes (keys from services/protocol/keys.py, payloads
from services/protocol/wire.py, all JSON with "v": 1):

- Every agent holds the liveliness token `mrcf/alive/{id}` and publishes RobotAnnounce on
  `mrcf/robot/{id}/spec` at start and every few seconds (the team of a mission that names
  none is the live robots that announced), RobotState on `mrcf/robot/{id}/state` every tick
  once started (`mission` = the mission id; role, task, leader, members, maxcost, cost,
  position, healthy, cumulative counters, task_states), and AgentEvents on
  `mrcf/robot/{id}/events`. The id in the payload must be the id in the key.
- Every agent answers queries on `mrcf/robot/{id}/mission` (payload MissionPackage) and
  `mrcf/robot/{id}/control` (payload Control) with one reply, an Ack with robot = its id,
  the query's mission_id and op, ok = True when it accepts. Repeated queries must be
  idempotent and acknowledged again (the first reply may have been lost). A start must
  keep the first start_at it got; step = floor((time - start_at) / tick_s), so a start that
  arrives late joins at the right step. An abort of a mission it does not hold may be
  answered ok = False: the commander counts any Ack to an abort as delivered.
- The world answers `mrcf/world/mission` and `mrcf/world/control` the same way with
  robot = "world", and publishes WorldState on `mrcf/world/state` (per mission: step,
  progress, achieved, dead, malfunctioning, active_time, completed) and WorldEvents on
  `mrcf/world/events`. The commander marks a mission completed when WorldState says
  completed or lists every task as achieved; `steps` is WorldState.step + 1.
- The commander publishes MissionAnnounce on `mrcf/mission/current` on every state change
  and every second (reliable), so the world and the fault injector learn start_at.

Distribution: MissionPackage (mission_id, the mission with `team` = the roster, roster,
tick_s = MRCF_TICK_S, seed) to the world, then to every roster robot in parallel; then
Control(start, start_at = now + 1 s) to the world and every robot in parallel. Every
delivery is retried until acknowledged (back-off 0.2 s doubling to 2 s, seeded jitter)
or the 60 s deadline of its phase, when the mission fails and everyone gets an abort.
See mission_commander/commander.py for how the pieces fit (missions.py, observer.py,
stream.py, views.py, distribution.py each hold their own rules), schemas.py for the rows
the REST API, the event stream and the replay share, config.py for the MRCF_* knobs.
"""
