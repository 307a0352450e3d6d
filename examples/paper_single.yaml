# The single-robot example of the paper (Sec. IV): whenever the alarm is sensed, reach a point
# within 1 m of [5, 5] within 10 s. The paper gives neither the start nor the input bound; from
# [0, 0] the goal disk is 6.07 m away, so 10 s need >= 0.43 m/s per axis (>= 0.61 m/s speed);
# max_speed [1, 1, 0.5] leaves margin.
name: paper-single
events: [alarm]
robots:
  r1: {model: holonomic, start: [0.0, 0.0, 0.0], max_speed: [1.0, 1.0, 0.5]}
spec: |
  G(alarm -> F[0,10] dist(r1, [5, 5]) < 1)
sim:
  duration: 30            # s
  rate_hz: 10
  events:
    - {t: 5.0, alarm: true}
