"""`dispatcher`: Open-RMF's dispatch rule, one auction per task, run in the step world
(`world.World`) over a lossy network.

Rules:
- A task enters the auction queue when it is released and its hard dependencies are
  achieved (the dispatcher has no other precedence awareness, and no deadline awareness).
  Tasks keep the order they entered in (their rank).
- A task of reqno k is staffed by k single-robot auctions, one after the other: an
  auction broadcasts a bid request to every robot taking part and closes WINDOW steps
  later (2 s at the 0.1 s tick); each capable robot not committed to the task, and not
  retiring, answers with its estimated finish (its committed tasks in rank order, the
  new one inserted at its rank: travel at its speed plus the work left, no waiting). The
  earliest finish wins (ties: id), robots already awarded the task aside; no bid, a new
  auction. The award is sent to the winner, again every RESEND steps until its
  acknowledgement arrives; then the next auction of the task opens.
- A robot commits to a task at the first award it receives (acknowledging every copy),
  drives to its committed tasks in rank order and waits at each site until the task's
  k committed robots are all there; they work while all are there and its hard
  dependencies are achieved. Ranking every robot's tasks alike means no robot waits on
  a robot that waits on it.
- Every message (bid request, bid, award, acknowledgement, and a robot's report of an
  achievement to the dispatcher) is delivered one step later, each delivery dropped with
  probability `loss` by `random.Random(f"dispatcher:{seed}")`, drawn in send order; a
  broadcast counts as one message sent, like the simulator's network. Achievement
  reports are resent every RESEND steps until acknowledged (acknowledgements counted).
- A robot told to retire takes nothing new, finishes the task it is working on and
  leaves; the dispatcher (which retires it) auctions its other commitments again.
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field

from robot_agent.core.model import RobotSpec
from services.lab.bench.online.streams import Stream
from services.lab.bench.online.world import Executed, World, travel_steps

WINDOW = 20  # steps: Open-RMF's 2 s bidding window at the 0.1 s tick
RESEND = 10  # steps: an unacknowledged award (or report) is sent again every 1 s
DISPATCHER = "dispatcher"


@dataclass(frozen=True)
class Msg:
    kind: str  # "request", "bid", "award", "ack", "report", "report-ack"
    src: str
    task: str
    auction: int = 0
    finish: int = 0


@dataclass
class Auction:
    id: int
    task: str
    closes: int
    bids: dict[str, int] = field(default_factory=dict)


@dataclass
class Award:
    auction: int
    task: str
    robot: str
    sent: int


class Net:
    """The lossy network of the module rules."""

    def __init__(self, loss: float, seed: int) -> None:
        self.loss = loss
        self.rng = random.Random(f"dispatcher:{seed}")
        self.sent = 0
        self.due: dict[int, list[tuple[str, Msg]]] = {}

    def send(self, step: int, msg: Msg, to: list[str]) -> None:
        self.sent += 1
        for dst in to:
            if self.loss and self.rng.random() < self.loss:
                continue
            self.due.setdefault(step + 1, []).append((dst, msg))

    def take(self, step: int) -> list[tuple[str, Msg]]:
        return self.due.pop(step, [])


class Dispatch:
    """The dispatcher and its robots, one step at a time (module rules)."""

    def __init__(self, stream: Stream, loss: float, seed: int) -> None:
        self.world = World(stream)
        self.net = Net(loss, seed)
        self.rank: dict[str, int] = {}  # task -> its place in the auction queue
        self.slots: dict[str, int] = {}  # task -> robots still to award
        self.awarded: dict[str, set[str]] = {}  # task -> robots awarded (dispatcher's view)
        self.open: dict[str, Auction] = {}  # task -> its running auction
        self.pending: dict[int, Award] = {}  # auction -> its award until acknowledged
        self.queue: dict[str, list[str]] = {r: [] for r in self.world.present}  # robot's
        self.retiring: set[str] = set()
        self.known_done: set[str] = set()  # achievements the dispatcher heard of
        self.reports: dict[str, tuple[str, int]] = {}  # task -> (robot, last sent)
        self.auctions = 0

    # --- the dispatcher -------------------------------------------------------------

    def _enqueue(self, s: int) -> None:
        for t in self.world.known(s):
            if t.id in self.rank or not all(d in self.known_done for d in t.hard_deps):
                continue
            self.rank[t.id] = len(self.rank)
            self.slots[t.id] = t.reqno
            self.awarded[t.id] = set()

    def _bidders(self) -> list[str]:
        return sorted(self.world.present - self.retiring)

    def _auction(self, s: int, tid: str) -> None:
        self.auctions += 1
        a = Auction(self.auctions, tid, s + WINDOW)
        self.open[tid] = a
        self.net.send(s, Msg("request", DISPATCHER, tid, a.id), self._bidders())

    def _dispatch(self, s: int, inbox: list[Msg]) -> None:
        for m in inbox:
            if m.kind == "bid":
                a = self.open.get(m.task)
                if a is not None and a.id == m.auction:
                    a.bids[m.src] = m.finish
            elif m.kind == "ack" and m.auction in self.pending:
                del self.pending[m.auction]
            elif m.kind == "report":
                self.known_done.add(m.task)
                self.net.send(s, Msg("report-ack", DISPATCHER, m.task), [m.src])
        self._enqueue(s)
        for tid in sorted(self.open, key=self.rank.__getitem__):
            a = self.open[tid]
            if a.closes > s:
                continue
            del self.open[tid]
            bids = sorted(
                (f, r)
                for r, f in a.bids.items()
                if r not in self.awarded[tid] and r not in self.retiring
            )
            if not bids:
                self._auction(s, tid)  # nobody heard or nobody bid: again
                continue
            winner = bids[0][1]
            self.awarded[tid].add(winner)
            self.slots[tid] -= 1
            self.pending[a.id] = Award(a.id, tid, winner, s)
            self.net.send(s, Msg("award", DISPATCHER, tid, a.id), [winner])
        for aw in sorted(self.pending.values(), key=lambda a: a.auction):
            if s - aw.sent >= RESEND:
                aw.sent = s
                self.net.send(s, Msg("award", DISPATCHER, aw.task, aw.auction), [aw.robot])
        busy = {aw.task for aw in self.pending.values()}
        for tid in sorted(self.slots, key=self.rank.__getitem__):
            if self.slots[tid] > 0 and tid not in self.open and tid not in busy:
                self._auction(s, tid)

    def retire(self, robot: str) -> None:
        """The dispatcher retires `robot`: its commitments not being worked on are
        auctioned again (the robot drops them itself)."""
        self.retiring.add(robot)
        for tid, robots in sorted(self.awarded.items()):
            if robot in robots and self.world.progress[tid] == 0:
                if tid in self.queue[robot]:
                    self.queue[robot].remove(tid)
                robots.discard(robot)
                self.slots[tid] += 1
        for key in [k for k, aw in self.pending.items() if aw.robot == robot]:
            del self.pending[key]

    # --- the robots -----------------------------------------------------------------

    def _estimate(self, robot: str, tid: str) -> int:
        spec = self.world.specs[robot]
        at, t = self.world.position[robot], self.world.now
        mine = sorted([*self.queue[robot], tid], key=self.rank.__getitem__)
        for task in mine:
            site = self.world.tasks[task].location
            t += travel_steps(at, site, spec.speed)
            t += self.world.tasks[task].work - self.world.progress[task]
            at = site
            if task == tid:
                break
        return t

    def _robot(self, s: int, robot: str, m: Msg) -> None:
        task = self.world.tasks[m.task]
        if m.kind == "request":
            if (
                robot not in self.retiring
                and task.reqcap <= self.world.caps[robot]
                and m.task not in self.queue[robot]
            ):
                bid = Msg("bid", robot, m.task, m.auction, self._estimate(robot, m.task))
                self.net.send(s, bid, [DISPATCHER])
        elif m.kind == "award":
            if robot in self.retiring:
                return
            if m.task not in self.queue[robot] and m.task not in self.world.achieved_at:
                self.queue[robot].append(m.task)
                self.queue[robot].sort(key=self.rank.__getitem__)
            self.net.send(s, Msg("ack", robot, m.task, m.auction), [DISPATCHER])
        elif m.kind == "report-ack":
            self.reports.pop(m.task, None)

    def _may_work(self, tid: str, robots: list[str]) -> bool:
        task = self.world.tasks[tid]
        committed = [r for r, q in self.queue.items() if tid in q and r in self.world.present]
        return (
            len(committed) >= task.reqno
            and set(committed) <= set(robots)
            and all(d in self.world.achieved_at for d in task.hard_deps)
        )

    # --- a step -----------------------------------------------------------------------

    def step(self, joins: list[RobotSpec], retires: list[str]) -> None:
        w = self.world
        s = w.now
        w.released(s)
        for spec in joins:
            w.join(spec)
            self.queue[spec.id] = []
        for r in retires:
            if r in w.present:
                self.retire(r)
        inbox: list[Msg] = []
        for dst, m in self.net.take(s):
            if dst == DISPATCHER:
                inbox.append(m)
            elif dst in w.present:
                self._robot(s, dst, m)
        self._dispatch(s, inbox)
        for tid, (robot, sent) in sorted(self.reports.items()):
            if s - sent >= RESEND:  # (the fleet adapter's, after a retiree left)
                self.reports[tid] = (robot, s)
                self.net.send(s, Msg("report", robot, tid), [DISPATCHER])
        for r in sorted(self.retiring & w.present):
            if not self.queue[r]:
                w.leave(r)
        targets = {r: (q[0] if q else None) for r, q in self.queue.items()}
        for tid in w.step(targets, self._may_work):
            members = sorted(r for r, q in self.queue.items() if tid in q)
            for r in members:
                self.queue[r].remove(tid)
            self.reports[tid] = (members[0], s)
            self.net.send(s, Msg("report", members[0], tid), [DISPATCHER])


def run_dispatcher(stream: Stream, loss: float, seed: int, max_steps: int) -> Executed:
    d = Dispatch(stream, loss, seed)
    joins, retires = stream.team_changes()
    while not d.world.done and d.world.now < max_steps:
        s = d.world.now
        d.step(joins.get(s, []), retires.get(s, []))
    return Executed(d.world.log, d.world.achieved_at, d.world.now, d.net.sent)
