"""A robot's own computer: its CBF-QP controller and the agent that drives its Create 2.

`models` says how a command moves the robot, `cbf` builds the barrier rows, `qp` solves them
with PIQP, `nominal` and `deadlock` shape the desired command, `team` computes every robot's
control point once per state, `controller` puts them together in the transport-free
`RobotController`, `safety` decides when the robot must hold
(estop, lost base, deadman, hazards, stale poses), and `agent` runs it all on Zenoh and the
serial port (with `prediction`, `margins`, `limits` and `journal` for latency, pose error,
settings and restarts).
"""
