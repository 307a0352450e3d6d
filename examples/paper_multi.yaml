# The four-robot simulation of the paper (Sec. IV, Fig. 4): holonomic robots r1..r4 with the
# paper's initial state x0 = [0,0,0, 0,1,0, 0,2,0, 0,2.75,0] and input bounds
# U = +-[0.7,0.7,0.5, 0.9,0.9,0.5, 0.65,0.65,0.5, 0.8,0.8,0.5]; the robots sense approach at
# t ~ 12 s and align at t ~ 14 s.
name: paper-multi
events: [approach, align]
robots:
  r1: {model: holonomic, start: [0.0, 0.0, 0.0], max_speed: [0.7, 0.7, 0.5]}
  r2: {model: holonomic, start: [0.0, 1.0, 0.0], max_speed: [0.9, 0.9, 0.5]}
  r3: {model: holonomic, start: [0.0, 2.0, 0.0], max_speed: [0.65, 0.65, 0.5]}
  r4: {model: holonomic, start: [0.0, 2.75, 0.0], max_speed: [0.8, 0.8, 0.5]}
spec: |
  reach1: F[0,10] dist(r1, [3, 1]) < 0.5
  reach2: F[5,15] dist(r2, [3, 2]) < 0.5
  reach3: F[0,10] dist(r3, [3, 0]) < 0.5
  reach4: F[0,10] dist(r4, [3, 2]) < 0.5
  apart:  G[0,30] (dist(r1, r2) > 0.3 & dist(r1, r3) > 0.3 & dist(r1, r4) > 0.3 & dist(r2, r3) > 0.3 & dist(r2, r4) > 0.3 & dist(r3, r4) > 0.3)
  approach1: G(approach -> F[0,10] dist(r1, [6, 2]) < 1)
  approach3: G(approach -> F[0,10] dist(r3, [6, 2]) < 1)
  align2: G(align -> F[0,10] abs(abs(r2.theta) - pi) < 0.1)
  align4: G(align -> F[0,10] abs(abs(r4.theta) - pi) < 0.1)
sim:
  duration: 30            # s
  rate_hz: 10
  events:
    - {t: 12.0, approach: true}
    - {t: 14.0, align: true}
