"""Create 2 drivers: the Open Interface bytes (`oi`), encoder odometry (`odometry`), the
pycreate2 adapter an onboard agent drives a robot with (`create2.Create2Driver`), and the
simulated Create 2 on a pty (`sim_create2.SimulatedCreate2` behind `fake_create.FakeCreate2`,
served by `fake_create.FakeCreateFleet`). Drivers know nothing of missions or specs."""
