"""Solution-quality benchmarks: public MTSP and MRTA instances, reference solvers, baselines.

Nothing here is used by the robots: readers, yardsticks and the `mrcf bench` commands.
"""
