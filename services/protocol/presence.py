"""Who is alive, by Zenoh liveliness tokens, with the fabric's blinks told apart from deaths.

A token's DELETE means its holder died only while this session stays connected: when the
router goes away (killed, restarted, or this process's own link drops), every remote
token vanishes at once and comes back when the connections do, each at its own pace. So:

- A deletion is *pending* at first. It is confirmed (the robot is lost) once this session
  has been connected for `confirm_s` since the deletion without the token coming back,
  and for `rejoin_s` since it last reconnected (the others reconnect too, each after its
  own retry period). A token that comes back first cancels it: nothing happened.
- While this session is disconnected nothing is confirmed: a robot is presumed dead
  only by its own liveliness, never because the fabric blinked.
- A robot whose token appears again after it was confirmed lost is *back* (a paused
  process that resumed, or a restarted one). What that means is the caller's business.

Pure and clock-free: the caller passes `now` and whether its session is connected
(`session.info.routers_zid()` non-empty); tests drive it directly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

CONFIRM_S = 0.3
REJOIN_S = 3.0
NEVER = float("-inf")


@dataclass
class Changes:
    """What `poll` decided: robots newly confirmed lost, and robots back after that."""

    lost: list[str] = field(default_factory=list)
    back: list[str] = field(default_factory=list)


class Presence:
    def __init__(self, confirm_s: float = CONFIRM_S, rejoin_s: float = REJOIN_S) -> None:
        self.confirm_s = confirm_s
        self.rejoin_s = rejoin_s
        self.alive: set[str] = set()  # tokens present, or deleted but not yet confirmed
        self.lost: set[str] = set()  # confirmed lost, token not back
        self._pending: dict[str, float] = {}  # robot -> when its token was deleted
        self._back: list[str] = []
        self._connected = True
        self._reconnected_at = NEVER

    def token(self, robot: str, present: bool, now: float) -> None:
        """A liveliness sample: `robot`'s token appeared (`present`) or was deleted."""
        if present:
            self._pending.pop(robot, None)
            if robot in self.lost:
                self.lost.discard(robot)
                self._back.append(robot)
            self.alive.add(robot)
        elif robot in self.alive and robot not in self._pending:
            self._pending[robot] = now

    def poll(self, now: float, connected: bool) -> Changes:
        """Confirm the deletions that are due; report the robots that came back."""
        if not connected:
            self._connected = False
            return Changes(back=self._take_back())
        if not self._connected:
            self._connected = True
            self._reconnected_at = now
        out = Changes(back=self._take_back())
        if now - self._reconnected_at < self.rejoin_s:
            return out
        for robot, since in sorted(self._pending.items()):
            if now - since >= self.confirm_s:
                del self._pending[robot]
                self.alive.discard(robot)
                self.lost.add(robot)
                out.lost.append(robot)
        return out

    def _take_back(self) -> list[str]:
        back, self._back = self._back, []
        return back

    @property
    def blinking(self) -> bool:
        """Deletions wait on the fabric (disconnected, or reconnected less than
        `rejoin_s` ago), not on the robots."""
        return not self._connected or bool(self._pending)
