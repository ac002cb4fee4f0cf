"""Pure domain strategies the core can be given (no I/O, time or randomness)."""
