"""The base station: automata, the planner, the a-priori checks and the run's records.

`automaton` builds one Spot automaton per item (`ProductAutomaton`, never multiplied out),
`planner` runs them side by side and picks the CBFs to switch on, `obligations` keeps the
per-instant obligations of triggered goals, `compatibility` says which propositions can hold
together, `apriori` reports what may go wrong before a run, `core` ties them into the
transport-free `BaseStationCore`, and `station` puts that core on Zenoh (with `recorder`,
`journal`, `scene`, `foxglove_out` and `connections` for the log, restarts, Foxglove and
access control). Design: docs/planner.md and docs/architecture.md.
"""
