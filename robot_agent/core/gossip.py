"""What a large team's Status re-broadcasts of a growing set of facts (completions, starts).

A small team re-broadcasts everything it knows in every Status (the paper). A large one
cannot: the sets grow with the mission. `Gossip` keeps the facts in the order they were
learnt and offers, per Status, the `recent` latest ones plus a `cycle`-long slice that
walks round all the older ones, so every fact is re-sent now and then while a Status stays
small. Deterministic: the slice advances by `cycle` at each snapshot.
"""

from __future__ import annotations


class Gossip:
    def __init__(self, recent: int = 8, cycle: int = 4) -> None:
        if recent < 1 or cycle < 1:
            raise ValueError("recent and cycle must be >= 1")
        self.recent = recent
        self.cycle = cycle
        self.items: list[str] = []
        self.cursor = 0

    def add(self, item: str) -> None:
        self.items.append(item)

    def snapshot(self) -> frozenset[str]:
        items, recent, cycle = self.items, self.recent, self.cycle
        older = len(items) - recent
        if older <= cycle:
            return frozenset(items)
        start = self.cursor % older
        part = items[start : min(start + cycle, older)]
        if len(part) < cycle:
            part += items[: cycle - len(part)]  # wrap round the older facts
        self.cursor = (start + cycle) % older
        return frozenset(part + items[-recent:])
