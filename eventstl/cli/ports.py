"""`--port DEV`: a serial device, checked before a driver opens it.

pyserial opens anything and then fails on its first terminal ioctl ("Inappropriate ioctl for
device" for /dev/null, a file or a folder); a user should read what is wrong with the path.
"""

from __future__ import annotations

import os
import stat

from eventstl.spec.errors import MissionError

_EXPECTED = "the Create 2's USB serial cable (e.g. /dev/ttyUSB0) or a fake-create pty"


def serial_device_problem(path: str) -> str | None:
    """Why `path` is not a serial device, None if it is one or cannot be told (missing or not
    permitted: the driver's own error says so)."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    if not stat.S_ISCHR(mode):
        kind = "a folder" if stat.S_ISDIR(mode) else "a file" if stat.S_ISREG(mode) else \
            "not a character device"
        return f"not a serial device ({kind}); expected {_EXPECTED}"
    try:
        # Non-blocking and no controlling terminal: opening has no effect on the line.
        descriptor = os.open(path, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    except OSError:
        return None
    try:
        if not os.isatty(descriptor):
            return f"not a serial device (a character device, no terminal); expected {_EXPECTED}"
    finally:
        os.close(descriptor)
    return None


def check_serial_device(path: str) -> None:
    """Raise MissionError (exit 2, naming `path`) if `path` is not a serial device."""
    problem = serial_device_problem(path)
    if problem is not None:
        raise MissionError(problem, path)
