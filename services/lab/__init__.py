"""The benchmark lab: experiments, benchmarks, the trace validator (see docs/design.md)."""
