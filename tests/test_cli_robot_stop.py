"""`eventstl robot-stop` on a simulated Create 2's pty (as a user or systemd's ExecStopPost=
runs it), `eventstl pose` without a robot to confirm, and the robot's start-up refusals."""

from __future__ import annotations

import json
import threading
import time

import pytest

from eventstl.cli import main
from eventstl.drivers.create2 import Create2Driver
from eventstl.drivers.fake_create import FakeCreate2
from eventstl.drivers.oi import OIMode
from eventstl.feedback import FeedbackKind
from eventstl.wire.keys import FleetKeys
from eventstl.wire.messages import encode, feedback_payload


def test_robot_stop_stops_a_driving_create_and_leaves_it_passive(wait_until, capsys):
    with FakeCreate2((0.0, 0.0, 0.0)) as fake:
        driver = Create2Driver(fake.port_path, frame_wait_s=0.0)
        driver.connect()
        try:
            driver.drive_wheels(300, 300)
            assert wait_until(lambda: fake.wheel_speeds_mm_s() == (300.0, 300.0))
            assert main(["robot-stop", "--port", fake.port_path]) == 0
            assert wait_until(lambda: fake.wheel_speeds_mm_s() == (0.0, 0.0)
                              and fake.mode == OIMode.PASSIVE)
        finally:
            driver.shutdown()
    assert f"stopped the Create 2 on {fake.port_path}" in capsys.readouterr().err


@pytest.mark.parametrize("argv, complaint", [
    (["robot-stop", "--port", "/dev/nonexistent-tty"], "/dev/nonexistent-tty: error: cannot stop"),
    (["robot", "r1", "--port", "/dev/nonexistent-tty"], "/dev/nonexistent-tty: error: cannot open"),
    (["robot", "r1", "--skew-limit", "0"], "--skew-limit must be a positive number"),
])
def test_bad_ports_and_limits_are_bad_input(argv, complaint, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert complaint in err and "Traceback" not in err


def test_pose_without_a_robot_to_confirm_exits_1(zenoh_router, capsys):
    code = main(["pose", "r1", "1.0", "2.0", "0.5", "--connect", zenoh_router.endpoint,
                 "--timeout", "1"])
    assert code == 1
    err = capsys.readouterr().err
    assert "robot r1 did not confirm its pose within 1 s" in err
    assert "pose not sent: nothing subscribes to eventstl/default/robot/r1/pose" in err


def test_pose_waits_for_the_agent_to_listen_then_puts_once(zenoh_router, wait_until, capsys):
    """An agent whose pose subscription is not known yet when `pose` starts (a loaded machine,
    or an agent still starting): the pose is put once it listens, and confirmed."""
    keys, session = FleetKeys(), zenoh_router.session
    told: list[dict] = []

    def on_pose(sample) -> None:  # answers as an agent on odometry does
        told.append(json.loads(sample.payload.to_bytes()))
        record = feedback_payload(1.0, FeedbackKind.POSE_SET, [], "told", robots=["r1"])
        session.put(keys.robot_feedback("r1"), encode("feedback", record))

    agent: list = []
    listener = session.declare_publisher(keys.robot_feedback("r1"))

    def agent_starts_late() -> None:
        # once `pose` is connected and listens for the confirmation, and a while after that
        assert wait_until(lambda: listener.matching_status.matching, timeout_s=30)
        time.sleep(1.0)
        agent.append(session.declare_subscriber(keys.robot_pose("r1"), on_pose))

    late = threading.Thread(target=agent_starts_late)
    late.start()
    try:
        code = main(["pose", "r1", "1.0", "2.0", "0.5", "--connect", zenoh_router.endpoint,
                     "--timeout", "20"])
    finally:
        late.join()
    assert code == 0, capsys.readouterr().err
    assert "robot r1 continues from (1 m, 2 m, 0.5 rad)" in capsys.readouterr().out
    assert told == [{"v": 1, "x": 1.0, "y": 2.0, "theta": 0.5}]


def test_pose_refuses_bad_input(capsys):
    assert main(["pose", "r/1", "0", "0", "0"]) == 2
    assert "robot id 'r/1' cannot be used in a Zenoh key" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stopped:  # argparse refuses it before anything is sent
        main(["pose", "r1", "nan", "0", "0"])
    assert stopped.value.code == 2
    assert "argument X: must be a finite number" in capsys.readouterr().err
