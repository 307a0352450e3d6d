"""Wheel calibration against a simulated Create 2 given known errors, through the real driver
(pycreate2 over the pty), judged by the simulated robot's true pose."""

from __future__ import annotations

import math
import time

import pytest

from eventstl.drivers.calibration import Segment, WheelCalibration, fit_calibration, run_calibration
from eventstl.drivers.create2 import Create2Driver
from eventstl.drivers.fake_create import FakeCreate2
from eventstl.geometry import CREATE2_WHEELBASE_M

RIGHT_SCALE, LEFT_SCALE, TURN_SCALE = 1.04, 0.94, 360.0 / 420.0


def test_the_fit_recovers_known_wheel_errors_from_exact_segments() -> None:
    true = WheelCalibration(1.05, 0.95, 0.26)
    c, t = 200.0, 2.0
    travel = 0.5 * (true.right_scale + true.left_scale) * c / 1000.0 * t
    drift = (true.right_scale - true.left_scale) * c / 1000.0 * t / true.wheelbase_m
    spin = (true.right_scale + true.left_scale) * c / 1000.0 * t / true.wheelbase_m
    segments = [Segment(c, c, t, (0.0, 0.0, 0.0), (travel, 0.0, drift), drift),
                Segment(c, -c, t, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), spin)]
    fitted = fit_calibration(segments)
    assert fitted.right_scale == pytest.approx(1.05)
    assert fitted.left_scale == pytest.approx(0.95)
    assert fitted.wheelbase_m == pytest.approx(0.26)


def test_a_calibration_needs_legs_and_turns() -> None:
    with pytest.raises(ValueError):
        fit_calibration([Segment(100, 100, 1.0, (0, 0, 0), (0.1, 0, 0), 0.0)])
    with pytest.raises(ValueError):
        WheelCalibration(2.0, 1.0, 0.235)


def _drift_over_half_a_metre(driver: Create2Driver, fake: FakeCreate2,
                             calibration: WheelCalibration | None) -> float:
    """Heading change (rad) of the true robot driving 'straight' for 0.5 m."""
    driver.calibration = calibration
    fake.set_pose(0.0, 0.0, 0.0)
    driver.drive_wheels(250, 250)
    deadline = time.monotonic() + 10.0
    while math.hypot(*fake.pose()[:2]) < 0.5 and time.monotonic() < deadline:
        time.sleep(0.005)
    driver.stop()
    return fake.pose()[2]


def test_calibration_of_a_simulated_create_fits_its_errors_and_corrects_its_driving() -> None:
    with FakeCreate2(wheel_scales=(RIGHT_SCALE, LEFT_SCALE), turn_scale=TURN_SCALE) as fake, \
            Create2Driver(fake.port_path) as driver:
        segments = run_calibration(driver.drive_wheels, fake.pose, side_m=0.3, speed_mm_s=250.0)
        fitted = fit_calibration(segments)
        raw_drift = _drift_over_half_a_metre(driver, fake, None)
        corrected_drift = _drift_over_half_a_metre(driver, fake, fitted)
    assert fitted.right_scale == pytest.approx(RIGHT_SCALE, abs=0.03)
    assert fitted.left_scale == pytest.approx(LEFT_SCALE, abs=0.03)
    # A turn over-counted by 420/360 is a wheelbase that much wider.
    assert fitted.wheelbase_m == pytest.approx(CREATE2_WHEELBASE_M / TURN_SCALE, rel=0.04)
    assert abs(raw_drift) > 0.15  # uncalibrated, the unequal wheels curve the path
    assert abs(corrected_drift) < 0.25 * abs(raw_drift)
