"""Print the systemd environment file of one robot's agent from the lab's fleet file.

    python fleet_env.py FLEET_FILE ROBOT_ID > /etc/eventstl/robot-ROBOT_ID.env

install.sh runs it; eventstl-robot@ROBOT_ID.service reads the result (EVENTSTL_FLEET,
EVENTSTL_CONNECT, EVENTSTL_PORT, EVENTSTL_POSE, EVENTSTL_WHEEL_CALIBRATION, EVENTSTL_BRC and
EVENTSTL_WHEEL_ACCEL_ARGS: `--wheel-accel M_S2` from the robot's `wheel_accel_m_s2`, empty
without one). A robot missing from the file, a bad pose source, BRC line, calibration or
acceleration, or a missing base endpoint is an error (exit 2), not a silent default.
"""

from __future__ import annotations

import sys

import yaml

POSE_SOURCES = ("odometry", "mocap")
BRC_LINES = ("none", "rts", "dtr")
"""`eventstl robot --brc`: which modem line of the cable drives the Create's BRC pin."""


def robot_env(fleet: dict, robot_id: str, path: str) -> str:
    robots = fleet.get("robots") or {}
    if robot_id not in robots:
        raise ValueError(f"{path}: error: no robot {robot_id!r} "
                         f"(robots: {', '.join(robots) or 'none'})")
    robot = robots[robot_id] or {}
    pose = robot.get("pose", "odometry")
    if pose not in POSE_SOURCES:
        raise ValueError(f"{path}: error: robot {robot_id}: pose must be one of "
                         f"{', '.join(POSE_SOURCES)}, got {pose!r}")
    brc = robot.get("brc", "none")
    if brc not in BRC_LINES:
        raise ValueError(f"{path}: error: robot {robot_id}: brc must be one of "
                         f"{', '.join(BRC_LINES)}, got {brc!r}")
    accel = robot.get("wheel_accel_m_s2")
    if accel is not None and (isinstance(accel, bool) or not isinstance(accel, (int, float))
                              or not accel > 0.0):
        raise ValueError(f"{path}: error: robot {robot_id}: wheel_accel_m_s2 must be a "
                         f"positive number (m/s^2), got {accel!r}")
    accel_args = "" if accel is None else f"--wheel-accel {float(accel):g}"
    endpoint = (fleet.get("base") or {}).get("endpoint")
    if not endpoint:
        raise ValueError(f"{path}: error: no base.endpoint (the base station's address the "
                         "robots connect to, e.g. tls/192.168.50.1:7447)")
    calibration = robot.get("calibration") or {}
    try:
        wheels = " ".join(f"{float(calibration.get(key, default)):g}" for key, default in
                          (("right_scale", 1.0), ("left_scale", 1.0), ("wheelbase_m", 0.235)))
    except (TypeError, ValueError, AttributeError):
        raise ValueError(f"{path}: error: robot {robot_id}: calibration must be "
                         "{right_scale, left_scale, wheelbase_m} numbers") from None
    return "\n".join([
        f"# Settings of eventstl-robot@{robot_id}.service, from {path}.",
        f"EVENTSTL_FLEET={fleet.get('fleet', 'default')}",
        f"EVENTSTL_CONNECT={endpoint}",
        f"EVENTSTL_PORT={robot.get('port', '/dev/create2')}",
        f"EVENTSTL_POSE={pose}",
        f"EVENTSTL_WHEEL_CALIBRATION={wheels}",
        f"EVENTSTL_BRC={brc}",
        f"EVENTSTL_WHEEL_ACCEL_ARGS={accel_args}",
    ]) + "\n"


def main(argv: list[str]) -> int:
    if len(argv) != 2:
        sys.stderr.write(__doc__)
        return 2
    path, robot_id = argv
    try:
        with open(path) as stream:
            fleet = yaml.safe_load(stream) or {}
        sys.stdout.write(robot_env(fleet, robot_id, path))
    except (OSError, yaml.YAMLError, ValueError) as error:
        sys.stderr.write(f"{error}\n")
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
