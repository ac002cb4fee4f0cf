"""The protocol layer: what crosses a process boundary (see docs/design.md)."""
