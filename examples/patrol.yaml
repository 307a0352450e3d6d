# Nested windows and alternatives: r1 patrols two stations (each visited in every 12 s
# window of [0, 40] s), r2 reaches its dock within 15 s and then stays 10 s there, and
# later reaches either of two spots.
name: patrol
robots:
  r1: {model: create2, start: [0.0, 0.0, 0.0]}          # x m, y m, theta rad
  r2: {model: create2, start: [0.0, -1.0, 0.0]}
spec: |
  station_a: G[0,40] F[0,12] dist(r1, [1.5, 0]) < 0.3
  station_b: G[0,40] F[0,12] dist(r1, [0, 1]) < 0.3
  dock: F[0,15] G[0,10] dist(r2, [-1, -1]) < 0.3
  either: F[26,40] (dist(r2, [1.5, -1.5]) < 0.3 | dist(r2, [-1.5, 0.5]) < 0.3)
  apart: G[0,55] dist(r1, r2) > 0.5
sim:
  duration: 55            # s: the last patrol window ends at 40 + 12 s
  rate_hz: 10
