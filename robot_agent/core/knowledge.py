"""A robot's knowledge of the tasks: views of others' activity, achieved and started.

Rules:
- A task is a candidate only when the robot is capable, its hard dependencies are known
  achieved and (*) its soft dependencies are known started (`deps_ok`). Knowledge of
  "achieved" and "started" only ever comes from robots that observed it at the task's
  site, so a robot can never start a task too early, whatever messages are lost.
- A `TaskView` holds what the robot knows of other robots' auction or coalition of one
  task; it lapses when no sign of them is recent enough (`expire`). A coalition heard of
  only from another robot's Warning (a rumour) is acted on but never passed on.
- Learning a completion ends the robot's own role in the task (a leader or member
  announces it once) and forgets the task's views, awards and pending bids.
- A grid over the capable tasks (`spatial.py`) holds those ready by this knowledge
  (`ready`): a completion or start learnt adds the tasks it unblocks. A large team hears
  of every completion, most far away: one nothing of mine hangs on (`remote`) is only
  remembered.
- A task's state (`task_state`) is derived from this knowledge, never stored.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from robot_agent.core.messages import Achieved, Observation, PeerLost, Status, Terminate
from robot_agent.core.model import Task
from robot_agent.core.states import Role, RoleEvent, TaskState

if TYPE_CHECKING:
    from robot_agent.core.robot import RobotCore

NEVER = -(10**9)
INF = float("inf")


@dataclass(slots=True)
class TaskView:
    """What this robot knows of other robots' activity on one task."""

    auctioneer: str | None = None
    auction_last: int = NEVER
    leader: str | None = None
    # Last first-hand sign of the coalition (a Status of one of its robots, a Release),
    # and last second-hand one (an award, another robot's Warning). Hearsay alone keeps
    # a view for less time, and is never passed on as a warning once it is old.
    heard: int = NEVER
    told: int = NEVER
    # The last second-hand sign came from another robot's Warning (not an award seen
    # first-hand): it is acted on but never passed on, or robots that keep auctioning the
    # task would keep re-telling each other about a coalition none of them has seen.
    rumour: bool = False
    # None until the leader's own Status (or the award) tells who the members are.
    members: tuple[str, ...] | None = None
    # The highest cost among the members a cheaper robot could replace (not the leader).
    maxcost: float = 0.0
    bid: bool = False  # this robot bid in the current auction of the task


@dataclass(slots=True)
class AwardInfo:
    auctioneer: str
    coalition: tuple[str, ...]
    costs: tuple[float, ...]
    expires: int


def view(core: RobotCore, task_id: str) -> TaskView:
    v = core.views.get(task_id)
    if v is None:
        v = core.views[task_id] = TaskView()
    return v


def deps_ok(core: RobotCore, task: Task) -> bool:
    achieved, started = core.achieved, core.started
    return all(d in achieved for d in task.hard_deps) and all(d in started for d in task.soft_deps)


def ready(core: RobotCore, task: Task) -> bool:
    """What the grid holds: a capable task ready to be taken up, by my knowledge."""
    return task.id not in core.achieved and deps_ok(core, task)


def unblock(core: RobotCore, task_id: str) -> None:
    """Add the tasks that `task_id`'s start or completion made ready to the grid."""
    grid = core.grid
    if grid is None:
        return
    for task in core.dependents.get(task_id, ()):
        # A cell not visited yet is filled by the holding rule when it is: nothing to do.
        if (
            grid.visited(task)
            and task.id not in core.achieved
            and deps_ok(core, task)
            and grid.add(task)
        ):
            grid_changed(core, task)


def grid_changed(core: RobotCore, task: Task) -> None:
    if core.hood is not None:
        core.hood.grid_changed(task)


def remote(core: RobotCore, task_id: str) -> bool:
    """Nothing of mine hangs on `task_id`: I am not involved in it and neither it nor
    a task depending on it lies in a grid cell I have visited (a cell not visited is
    filled from what I know when it is)."""
    if (
        task_id == core.task
        or task_id in core.views
        or task_id in core.awards
        or task_id in core.pending_bids
    ):
        return False
    visited = core.visited_cells
    for c in core.footprints.get(task_id, ()):  # noqa: SIM110 - a loop: no generator
        if c in visited:
            return False
    return True


def learn_started(core: RobotCore, task_id: str) -> None:
    if core.scoped and not core.starts_matter:
        # No task waits on a start (no soft dependency): a large team keeps none, as
        # its Status gossips none (a set as large as `achieved` in every robot).
        return
    if task_id not in core.started:
        core.started.add(task_id)
        if core.scoped or core.plan_scoped:
            core.gossip_started.add(task_id)
        else:
            core.started_snap = frozenset(core.started)
        unblock(core, task_id)


def learn_achieved(core: RobotCore, task_id: str, via: str) -> None:
    if task_id in core.achieved or task_id not in core.tasks:
        return
    core.achieved.add(task_id)
    if core.scoped:
        core.gossip_achieved.add(task_id)
        if remote(core, task_id):
            # A large team hears of every completion, most of them far away: only
            # remember it (and its start), as the full path below would.
            if core.starts_matter and task_id not in core.started:
                core.started.add(task_id)
                core.gossip_started.add(task_id)
            return
    elif core.plan_scoped:
        core.gossip_achieved.add(task_id)
    else:
        core.achieved_snap = frozenset(core.achieved)
    if core.grid is not None:
        if core.grid.remove(task_id):
            grid_changed(core, core.tasks[task_id])
        unblock(core, task_id)
    learn_started(core, task_id)
    if via == "rebroadcast" and not (core.scoped or core.plan_scoped):  # gossip: normal
        core.fx.warn("missed_update", task_id, "completion learned from a re-broadcast")
    core.views.pop(task_id, None)
    core.awards.pop(task_id, None)
    core.pending_bids.pop(task_id, None)
    duty = core.duty
    if duty is not None and duty.task == task_id:
        if duty.role in (Role.LEADER, Role.MEMBER) and task_id not in core.announced:
            core.announced.add(task_id)
            core.fx.send(Achieved(core.id, task_id))
        core.change_role(RoleEvent.FINISH, None)


def merge(core: RobotCore, m: Status) -> None:
    """Precaution 3: learn the completions and starts a peer's Status re-broadcasts."""
    if not m.achieved <= core.achieved:
        unknown = m.achieved - core.achieved
        for done in sorted(unknown):
            learn_achieved(core, done, via="rebroadcast")
    if m.started and not m.started <= core.started:
        new = frozenset(m.started & core.tasks.keys()) - core.started
        if core.hood is not None:
            new = core.hood.relevant_facts(core, new)
        for x in sorted(new):
            learn_started(core, x)


def on_observation(core: RobotCore, obs: Observation) -> None:
    core.position = obs.position
    core.at_site = obs.at_site
    if obs.at_site is None or obs.at_site != core.task:
        return
    task_id = obs.at_site
    was = core.progress.get(task_id, 0)
    if obs.progress > was:
        core.progress[task_id] = obs.progress
        core.progress_heard += obs.progress - was
    if obs.progress > 0:
        learn_started(core, task_id)
    if obs.achieved:
        learn_achieved(core, task_id, via="observed")
        return
    if not obs.effective and core.healthy:
        malfunction(core, task_id)


def malfunction(core: RobotCore, task_id: str) -> None:
    """Precaution 7: my share has no effect any more. Leave, and never bid again."""
    core.healthy = False
    core.fx.warn("malfunction", task_id, "own execution has no effect: leaving the task")
    duty = core.duty
    if duty is not None:
        core.driver(duty).abandon(core, duty, task_id)
        core.change_role(RoleEvent.LEAVE, None)


def on_achieved(core: RobotCore, m: Achieved) -> None:
    learn_achieved(core, m.task, via="message")


def on_terminate(core: RobotCore, m: Terminate) -> None:
    v = core.views.get(m.task)
    if v is not None and v.leader == m.src:
        v.leader, v.members = None, None


# -------------------------------------------------------------------- lapses and expiry


def auction_stale(core: RobotCore, v: TaskView) -> bool:
    """An auctioneer is known for the view's task, but not heard for too long."""
    return v.auctioneer is not None and core.now - v.auction_last > core.params.auction_timeout


def coalition_lapsed(core: RobotCore, v: TaskView) -> bool:
    """A coalition is known for the view's task, but no sign of it is recent enough."""
    return v.leader is not None and not view_alive(core, v)


def view_alive(core: RobotCore, v: TaskView) -> bool:
    p, now = core.params, core.now
    return now - v.heard <= p.coalition_timeout or now - v.told <= p.leader_timeout


def coalition_heard(core: RobotCore, t: str, leader: str, m: Status) -> None:
    v = view(core, t)
    v.leader, v.heard, v.auctioneer = leader, core.now, None
    v.members, v.maxcost = m.members, m.maxcost


def expire(core: RobotCore) -> None:
    now = core.now
    due = [t for t, v in core.views.items() if auction_stale(core, v) or coalition_lapsed(core, v)]
    for t in sorted(due):
        v = core.views[t]
        if auction_stale(core, v):
            v.auctioneer = None
            if v.bid:
                v.bid = False
                core.fx.warn("auctioneer_silent", t, "auction never closed: task free again")
        if coalition_lapsed(core, v):
            v.leader, v.members = None, None
            core.fx.warn("award_unclaimed", t, "no coalition heard: task free again")
    for t in [t for t, a in core.awards.items() if a.expires < now]:
        del core.awards[t]
    for d in (core.pending_bids, core.cooldown):
        for t in [t for t, until in d.items() if until < now]:
            del d[t]


# -------------------------------------------------------------------- task states


def task_state(core: RobotCore, task_id: str) -> TaskState:
    if task_id in core.achieved:
        return TaskState.ACHIEVED
    duty = core.duty
    if duty is not None and duty.task == task_id:
        if duty.role is Role.AUCTIONEER:
            return TaskState.SELECTED
        return TaskState.OWN if core.at_site == task_id else TaskState.READY
    if task_id in core.awards:
        return TaskState.AWARDED
    v = core.views.get(task_id)
    if v is not None and v.leader is not None:
        return TaskState.OTHERS
    if v is not None and v.auctioneer is not None:
        return TaskState.AUCTIONED
    return TaskState.FREE


def task_states(core: RobotCore) -> dict[str, TaskState]:
    """`task_state` of every task in a state other than free or achieved, by id: only
    my own task, my awards and my views of others' auctions and coalitions can be,
    so the mission is not walked (a robot's state is published every few ticks)."""
    ids = set(core.views) | set(core.awards)
    if core.task is not None:
        ids.add(core.task)
    out: dict[str, TaskState] = {}
    for t in sorted(ids):
        state = task_state(core, t)
        if state is not TaskState.FREE and state is not TaskState.ACHIEVED:
            out[t] = state
    return out


def on_peer_lost(core: RobotCore, m: PeerLost) -> None:
    """A peer's presence vanished: act now instead of waiting out the silence timeouts
    (precautions 4, 5 and 6 with a faster detector)."""
    robot = m.robot
    if robot == core.id:
        return
    core.robots_last.pop(robot, None)
    core.lost.add(robot)
    duty = core.duty
    if duty is not None:
        core.driver(duty).peer_lost(core, duty, robot)
    for v in core.views.values():
        if v.auctioneer == robot:
            v.auctioneer = None
