# Nested windows after an alarm: each time it comes, r1 reaches the exit within 10 s and
# stays there 5 s, and r2 watches its station (there in every 8 s window) for 12 s after each
# instant of the alarm. At the second alarm r1 is still in the exit, so its stay starts at
# once and it leaves for `back` only after 5 s.
name: after-alarm
events: [alarm]
robots:
  r1: {model: create2, start: [0, 0, 0]}          # x m, y m, theta rad
  r2: {model: create2, start: [1, 1, 0]}
spec: |
  goal: F[0,8] dist(r2, [1.5, 1.5]) < 0.3
  exit: G(alarm -> F[0,10] G[0,5] dist(r1, [0, -1]) < 0.5)
  watch: G(alarm -> G[0,12] F[0,8] dist(r2, [-1, 1]) < 0.3)
  back: F[20,32] dist(r1, [1, 0.5]) < 0.3
  later: F[32,42] dist(r2, [1.5, -0.5]) < 0.3
  apart: G dist(r1, r2) > 0.4
sim:
  duration: 45            # s
  rate_hz: 10
  events:
    - {t: 8.0, alarm: true}
    - {t: 12.0, alarm: false}
    - {t: 20.0, alarm: true}
    - {t: 21.0, alarm: false}
