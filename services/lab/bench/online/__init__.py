"""`mrcf bench online`: streams of arriving tasks, mrcf against a central re-planner and a
dispatcher (docs/online.md)."""
