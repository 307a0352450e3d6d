"""`eventstl calibrate`: a simulated Create 2 with known wheel errors, its true pose on a real
Zenoh mocap key, the real driver on its pty; the fit lands in the fleet file, comments kept."""

from __future__ import annotations

import dataclasses
import threading

import pytest
import yaml
from conftest import free_tcp_port

from eventstl.cli import main
from eventstl.cli.calibrate import with_calibration
from eventstl.drivers.calibration import WheelCalibration
from eventstl.drivers.fake_create import FakeCreate2
from eventstl.geometry import CREATE2_WHEELBASE_M
from eventstl.spec.errors import MissionError
from eventstl.wire.acl import access_control
from eventstl.wire.keys import FleetKeys
from eventstl.wire.messages import mocap_payload
from eventstl.wire.pki import identities, init_lab
from eventstl.wire.session import Security, open_session, put_json

FLEET_TEXT = """\
# the lab's fleet
robots:
  r1:
    host: create-r1.lab.local    # rides on r1
    port: /dev/create2
  r2: {port: /dev/create2}
"""
CALIBRATION = WheelCalibration(1.03, 0.96, 0.25)


def test_a_calibration_is_added_to_the_robot_and_the_comments_stay() -> None:
    text = with_calibration(FLEET_TEXT, "fleet.yaml", "r1", CALIBRATION)
    assert "# rides on r1" in text and text.startswith("# the lab's fleet")
    robot = yaml.safe_load(text)["robots"]["r1"]
    assert robot["calibration"] == {"right_scale": 1.03, "left_scale": 0.96,
                                    "wheelbase_m": 0.25}
    assert robot["port"] == "/dev/create2"
    again = with_calibration(text, "fleet.yaml", "r1", WheelCalibration(1.0, 1.0, 0.24))
    assert yaml.safe_load(again)["robots"]["r1"]["calibration"]["wheelbase_m"] == 0.24
    assert again.count("calibration:") == 1


@pytest.mark.parametrize(("robot", "says"), [("r2", "block mapping"), ("r9", "no robots.r9")])
def test_robots_the_calibration_cannot_go_into_are_refused(robot, says) -> None:
    with pytest.raises(MissionError, match=says):
        with_calibration(FLEET_TEXT, "fleet.yaml", robot, CALIBRATION)


def _calibrate(router_session, endpoint: str, fleet_file, *options: str) -> int:
    """Run `eventstl calibrate r1` with the Create's true pose on the router's mocap/r1."""
    keys = FleetKeys("caltest")
    stop = threading.Event()
    with FakeCreate2(wheel_scales=(1.05, 0.95), turn_scale=0.9) as fake:
        def publish() -> None:
            while not stop.wait(0.02):
                put_json(router_session, keys.mocap("r1"), "mocap",
                         mocap_payload(0.0, *fake.pose()))

        mocap = threading.Thread(target=publish, daemon=True)
        mocap.start()
        try:
            return main(["calibrate", "r1", "--port", fake.port_path, "--connect", endpoint,
                         "--fleet", "caltest", "--fleet-file", str(fleet_file), "--side",
                         "0.25", "--speed", "300", *options])
        finally:
            stop.set()
            mocap.join()


def test_calibrate_fits_a_simulated_create_and_writes_the_fleet_file(zenoh_router, tmp_path
                                                                     ) -> None:
    fleet_file = tmp_path / "fleet.yaml"
    fleet_file.write_text(FLEET_TEXT)
    code = _calibrate(zenoh_router.session, zenoh_router.endpoint, fleet_file)
    assert code == 0
    fitted = yaml.safe_load(fleet_file.read_text())["robots"]["r1"]["calibration"]
    assert fitted["right_scale"] == pytest.approx(1.05, abs=0.03)
    assert fitted["left_scale"] == pytest.approx(0.95, abs=0.03)
    assert fitted["wheelbase_m"] == pytest.approx(CREATE2_WHEELBASE_M / 0.9, rel=0.05)


def test_calibrate_on_the_secure_network_connects_as_the_robots_own_identity(tmp_path) -> None:
    """The router enforces the lab's access control: r1 may watch its own mocap/r1."""
    lab = tmp_path / "pki"
    init_lab(lab, ["r1"])
    rules = access_control(identities(lab), FleetKeys("caltest"), ["r1"], [])
    base = Security.from_directory(lab, "base")
    endpoint = f"tls/127.0.0.1:{free_tcp_port()}"
    fleet_file = tmp_path / "fleet.yaml"
    fleet_file.write_text(FLEET_TEXT)
    with open_session("router", listen=endpoint,
                      security=dataclasses.replace(base, access_control=rules)) as router:
        code = _calibrate(router, endpoint, fleet_file, "--secure", str(lab))
    assert code == 0
    assert yaml.safe_load(fleet_file.read_text())["robots"]["r1"]["calibration"][
        "right_scale"] == pytest.approx(1.05, abs=0.03)


def test_calibrate_without_motion_capture_says_so(zenoh_router, capsys) -> None:
    with FakeCreate2() as fake:
        code = main(["calibrate", "r1", "--port", fake.port_path, "--connect",
                     zenoh_router.endpoint, "--fleet", "nomocap"])
    assert code == 1
    assert "no motion capture on eventstl/nomocap/mocap/r1" in capsys.readouterr().err
    assert fake.wheel_speeds_mm_s() == (0.0, 0.0)


def test_calibrate_without_a_router_names_the_endpoint_it_tried(free_port, capsys) -> None:
    with FakeCreate2() as fake:
        assert main(["calibrate", "r1", "--port", fake.port_path,
                     "--connect", f"tcp/127.0.0.1:{free_port}"]) == 1
    err = capsys.readouterr().err
    assert f"no Zenoh router answered at tcp/127.0.0.1:{free_port} within 3 s" in err
    assert "None" not in err and "Timeout!" not in err  # not Zenoh's own text
    assert fake.wheel_speeds_mm_s() == (0.0, 0.0)


def test_the_robot_refuses_an_impossible_calibration_before_connecting(capsys) -> None:
    code = main(["robot", "r1", "--wheel-calibration", "3", "1", "0.235",
                 "--connect", "tcp/127.0.0.1:9"])
    assert code == 2
    assert "--wheel-calibration: right_scale must be in [0.5, 1.5]" in capsys.readouterr().err
