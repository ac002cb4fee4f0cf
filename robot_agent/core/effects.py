"""The effects sink: what one step of a robot's core sends and records.

Rules:
- A step's effects are data (h11's events as values): the messages to send and the
  `CoreEvent`s for the trace, each list in the order the core produced them. The driver
  gets both in the step's `Outbox`; `begin` starts a step's fresh lists.
- A warning is a `CoreEvent` naming the precaution that fired (`docs/design.md`, "Core");
  `warnings` counts them over the robot's life.
- A role change records the old role's end, then the new role's begin.
"""

from __future__ import annotations

from robot_agent.core.messages import Command, CoreEvent, Message, Outbox
from robot_agent.core.states import Role


class Effects:
    def __init__(self) -> None:
        self.messages: list[Message] = []
        self.events: list[CoreEvent] = []
        self.warnings = 0

    def begin(self) -> None:
        """A new step: fresh lists (the last step's were handed to the driver)."""
        self.messages = []
        self.events = []

    def send(self, msg: Message) -> None:
        self.messages.append(msg)

    def warn(self, precaution: str, task: str | None, reason: str) -> None:
        self.warnings += 1
        self.events.append(CoreEvent("warning", task, precaution=precaution, reason=reason))

    def role_changed(
        self, old: Role | None, old_task: str | None, new: Role | None, new_task: str | None
    ) -> None:
        if old is not None:
            self.events.append(CoreEvent("role", old_task, op="end", role=old.value))
        if new is not None:
            self.events.append(CoreEvent("role", new_task, op="begin", role=new.value))

    def outbox(self, command: Command) -> Outbox:
        return Outbox(self.messages, command, self.events)
