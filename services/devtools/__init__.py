"""Developer tools: the CLI, the launcher, replay, the testbed, chaos (see docs/design.md)."""
