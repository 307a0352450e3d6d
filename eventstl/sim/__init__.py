"""Simulation: the same base station and controllers without robots, and their outputs.

`stack` runs the full stack on one machine (base station, one `eventstl robot` per robot on a
simulated Create 2 over a pty, and `world` for motion capture); `fast` runs the planner and the
controllers in one process in virtual time, with `fast_world`, `disturbances` and `profiles`
for a world that is not ideal; `scenarios` generates missions, `sweep` runs many seeds,
`truth` judges a run on the true poses and `plot` draws it.
"""
