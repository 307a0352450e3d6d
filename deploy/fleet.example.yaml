# The lab's fleet: the base station's address, and each robot's Create 2 cable and pose source.
# install.sh reads it (`sudo deploy/install.sh robot r1 --fleet-file /path/to/fleet.yaml`) to
# write /etc/eventstl/robot-r1.env, the settings of the eventstl-robot@r1 service. Robot ids
# must be the ids of the mission files you run (`robots:` in the mission).
fleet: default                   # key prefix eventstl/default/...; another name needs --fleet NAME everywhere
base:
  endpoint: tls/192.168.50.1:7447  # what robots and `eventstl event|estop|status` connect to
                                   # (tls/: the secure setup; tcp/ with install.sh --open)
robots:
  r1:                           # run `install.sh robot r1` on the computer riding on robot r1
    port: /dev/create2           # its Create 2 cable (deploy/99-create2.rules makes this name)
    pose: mocap                  # mocap (poses from the motion-capture bridge) or odometry
    brc: none                    # none, or rts/dtr: the cable's modem line wired to BRC, which
                                 # wakes a sleeping Create and keeps one in Passive awake
    # calibration: {right_scale: 1.0, left_scale: 1.0, wheelbase_m: 0.235}
    #                            # written by `eventstl calibrate r1 --fleet-file FILE`
    # wheel_accel_m_s2: 1.0      # the wheels' largest acceleration, as you measured it: the
    #                            # controller keeps its commands within it (--wheel-accel)
  r2:
    port: /dev/create2
    pose: mocap
