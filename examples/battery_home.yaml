# r1 drives out, waits there, and goes home in time once its battery drops below 20 %.
# It starts at 21 %, so at the simulators' drain (180 mA idle, 2,696 mAh) the charge
# crosses 0.2 after about 8.5 minutes: `eventstl sim examples/battery_home.yaml --fast`.
name: battery-home
robots:
  r1: {model: create2, start: [0, 0, 0]}
spec: |
  out: F[0,20] dist(r1, [2, 0]) < 0.2
  home: G(r1.battery < 0.2 -> F[0,120] dist(r1, [0, 0]) < 0.2)
sim:
  duration: 650
  rate_hz: 5
  battery: {r1: 0.21}
