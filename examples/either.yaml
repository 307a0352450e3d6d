# Alternatives under U and the nested forms: r1 visits one of two stations in every 6 s window
# of [0, 20] s (whichever it reaches; after a trip to near the west one it goes back to that
# one), r2 keeps to the left or below until it reaches its goal (the alternative it is in at
# the start), r3 reaches one of two docks within 10 s and stays there 6 s.
name: either
robots:
  r1: {model: create2, start: [0, 0, 0]}          # x m, y m, theta rad
  r2: {model: create2, start: [-1.5, -1.5, 0]}
  r3: {model: create2, start: [0, 1.5, 0]}
spec: |
  watch: G[0,20] F[0,6] (dist(r1, [1, 0]) < 0.3 | dist(r1, [-1, 0]) < 0.3)
  away: F[8,14] dist(r1, [-1, 1]) < 0.3
  lane: (r2.x > 1 | r2.y < -1) U[0,12] dist(r2, [1.5, -1.5]) < 0.3
  dock: F[0,10] G[0,6] (dist(r3, [1.5, 1.5]) < 0.3 | dist(r3, [-1.5, 1.5]) < 0.3)
  apart: G separated(0.4)
sim:
  duration: 27            # s: the last window of watch ends at 20 + 6 s
  rate_hz: 10
