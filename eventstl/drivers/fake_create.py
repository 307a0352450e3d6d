"""Simulated Create 2s that speak the real Open Interface over pseudo-terminals.

Each `FakeCreate2` opens a pty pair in raw mode and serves a `SimulatedCreate2` on the master
side; its `port_path` (the slave, /dev/pts/N) opens in pycreate2 or pyserial exactly as
/dev/ttyUSB0 does. One `FakeCreateFleet` thread serves any number of them (a world simulator runs
one per robot); a FakeCreate2 made without a fleet gets a private one. Time is the real monotonic
clock, so the robot moves in real time.

Fault injection for tests: unsolicited text in the output, dropped or corrupted output bytes, a
disconnect (the pty vanishes, as a pulled USB cable does) and a robot that stops answering.

All file-descriptor work (opening, polling, closing ptys) happens on the fleet's thread; other
threads reach it through `FakeCreateFleet._call`, and reach the robot model under a lock.
"""

from __future__ import annotations

import logging
import math
import os
import pty
import select
import termios
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

from eventstl.drivers import oi
from eventstl.drivers.odometry import Pose
from eventstl.drivers.oi import PASSIVE_SLEEP_S, OIMode
from eventstl.drivers.sim_create2 import LoggedCommand, SimStats, SimulatedCreate2

log = logging.getLogger(__name__)

MAX_UNREAD_OUTPUT_BYTES = 8192  # beyond this, bytes nobody reads are lost, as on a real wire
CORRUPTION_MASK = 0xA5
_Result = TypeVar("_Result")


@dataclass
class _OutputFault:
    """Pending damage to the output: let `skip` bytes through, then drop or flip `count`."""

    drop: bool
    skip: int
    count: int


@dataclass(frozen=True)
class LinkStats:
    """Byte counters of one simulated robot's serial link."""

    bytes_in: int
    bytes_out: int
    bytes_lost: int  # output dropped: by fault injection, unread overflow, or while disconnected


class FakeCreateFleet:
    """One thread serving simulated Create 2s on ptys: reads commands, sends replies and stream
    frames on time (every 15 ms per streaming robot)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self._robots: list[FakeCreate2] = []  # touched only on the server thread
        self._jobs: list[Callable[[], None]] = []
        self._jobs_lock = threading.Lock()
        self._stopping = False
        self._wake_read, self._wake_write = os.pipe()
        os.set_blocking(self._wake_read, False)
        os.set_blocking(self._wake_write, False)
        self._thread = threading.Thread(target=self._serve, name="fake-create-fleet", daemon=True)
        self._thread.start()

    def add(self, start_pose: Pose = (0.0, 0.0, 0.0), **options: object) -> FakeCreate2:
        """A new simulated robot served by this fleet; options as for FakeCreate2."""
        return FakeCreate2(start_pose, fleet=self, **options)  # type: ignore[arg-type]

    def robots(self) -> list[FakeCreate2]:
        return self._call(lambda: list(self._robots))

    def close(self) -> None:
        """Close every robot (their ptys vanish) and stop the thread."""
        if not self._thread.is_alive():
            return
        for robot in self.robots():
            robot.close()
        self._stopping = True
        self._wake()
        self._thread.join()
        os.close(self._wake_read)
        os.close(self._wake_write)

    def __enter__(self) -> FakeCreateFleet:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    def _call(self, job: Callable[[], _Result]) -> _Result:
        """Run job on the server thread and return its result (or raise its exception)."""
        if threading.current_thread() is self._thread:
            return job()
        if not self._thread.is_alive() or self._stopping:
            raise RuntimeError("the fake Create 2 fleet is closed")
        done = threading.Event()
        outcome: dict[str, object] = {}

        def run() -> None:
            try:
                outcome["result"] = job()
            except BaseException as error:  # handed back to the calling thread
                outcome["error"] = error
            finally:
                done.set()

        with self._jobs_lock:
            self._jobs.append(run)
        self._wake()
        while not done.wait(0.5):
            if not self._thread.is_alive():
                raise RuntimeError("the fake Create 2 fleet thread died")
        if "error" in outcome:
            raise outcome["error"]  # type: ignore[misc]
        return outcome["result"]  # type: ignore[return-value]

    def _wake(self) -> None:
        try:
            os.write(self._wake_write, b"\0")
        except BlockingIOError:
            pass  # a wake-up is already pending

    def _run_jobs(self) -> None:
        with self._jobs_lock:
            jobs, self._jobs = self._jobs, []
        for job in jobs:
            job()

    def _serve(self) -> None:
        try:
            while True:
                self._run_jobs()
                if self._stopping:
                    return
                self._serve_once()
        except Exception:
            log.exception("fake Create 2 fleet thread failed")
            raise

    def _serve_once(self) -> None:
        now = self.clock()
        due = min((robot._next_due() for robot in self._robots), default=math.inf)
        timeout_ms = None if due == math.inf else max(0, math.ceil((due - now) * 1000.0))
        poller = select.poll()
        poller.register(self._wake_read, select.POLLIN)
        by_fd: dict[int, FakeCreate2] = {}
        for robot in self._robots:
            if robot._master >= 0:
                events = select.POLLIN | (select.POLLOUT if robot._has_output() else 0)
                poller.register(robot._master, events)
                by_fd[robot._master] = robot
        for fd, events in poller.poll(timeout_ms):
            if fd == self._wake_read:
                while True:
                    try:
                        if not os.read(self._wake_read, 4096):
                            break
                    except BlockingIOError:
                        break
            elif events & (select.POLLIN | select.POLLERR | select.POLLHUP):
                by_fd[fd]._on_readable()
        now = self.clock()
        for robot in self._robots:
            robot._on_timer(now)
            robot._flush()

    def _attach(self, robot: FakeCreate2) -> None:
        self._robots.append(robot)

    def _detach(self, robot: FakeCreate2) -> None:
        if robot in self._robots:
            self._robots.remove(robot)


class FakeCreate2:
    """A simulated Create 2 on a pty.

    port_path is the slave pty to give pycreate2/pyserial; with link, that path also becomes a
    symlink to it (replaced if it is a stale symlink; removed by close()). Options: start_pose
    (x m, y m, theta rad), seed, slip_fraction, speed_noise_mm_s, speed_step_mm_s, motor_lag_s,
    accel_limit_mm_s2, turn_scale, wheel_scales, frame_spacing_s, battery_fraction,
    sleep_after_s (Passive mode's five minutes); see SimulatedCreate2.
    Default: exact and noiseless.
    """

    def __init__(
        self,
        start_pose: Pose = (0.0, 0.0, 0.0),
        *,
        link: str | os.PathLike[str] | None = None,
        fleet: FakeCreateFleet | None = None,
        seed: int | None = None,
        slip_fraction: float = 0.0,
        speed_noise_mm_s: float = 0.0,
        speed_step_mm_s: float = 0.0,
        motor_lag_s: float = 0.0,
        accel_limit_mm_s2: float = 0.0,
        turn_scale: float = 1.0,
        wheel_scales: tuple[float, float] = (1.0, 1.0),
        frame_spacing_s: tuple[float, float] = (oi.STREAM_PERIOD_S, oi.STREAM_PERIOD_S),
        battery_fraction: float = 0.9,
        sleep_after_s: float = PASSIVE_SLEEP_S,
    ) -> None:
        self._own_fleet = fleet is None
        self._fleet = fleet if fleet is not None else FakeCreateFleet()
        self._clock = self._fleet.clock
        self._lock = threading.Lock()
        self._robot = SimulatedCreate2(
            start_pose,
            self._clock(),
            seed=seed,
            slip_fraction=slip_fraction,
            speed_noise_mm_s=speed_noise_mm_s,
            speed_step_mm_s=speed_step_mm_s,
            motor_lag_s=motor_lag_s,
            accel_limit_mm_s2=accel_limit_mm_s2,
            turn_scale=turn_scale,
            wheel_scales=wheel_scales,
            frame_spacing_s=frame_spacing_s,
            battery_fraction=battery_fraction,
            sleep_after_s=sleep_after_s,
        )
        self._link = Path(link) if link is not None else None
        self._master = -1
        self._slave = -1
        self._port_path = ""
        self._out = bytearray()
        self._faults: list[_OutputFault] = []
        self._frame_insert = b""
        self._answering = True
        self._brc_low = False
        self._closed = False
        self._bytes_in = 0
        self._bytes_out = 0
        self._bytes_lost = 0
        try:
            self._fleet._call(self._open_pty)
            self._fleet._call(lambda: self._fleet._attach(self))
        except BaseException:
            if self._own_fleet:
                self._fleet.close()
            raise

    # ---- lifecycle -------------------------------------------------------------------------

    @property
    def port_path(self) -> str:
        """The slave pty (/dev/pts/N) of the current connection."""
        return self._port_path

    def close(self) -> None:
        """Stop serving; the pty and the link vanish. Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._fleet._call(self._close_pty)
        self._fleet._call(lambda: self._fleet._detach(self))
        if self._own_fleet:
            self._fleet.close()

    def __enter__(self) -> FakeCreate2:
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.close()

    # ---- the physical world ----------------------------------------------------------------

    def _now(self) -> SimulatedCreate2:
        """The model, advanced to the current time (call with the lock held)."""
        self._robot.advance(self._clock())
        return self._robot

    @property
    def mode(self) -> OIMode:
        with self._lock:
            return self._robot.mode

    def pose(self) -> Pose:
        """True pose now: (x m, y m, theta rad in [-pi, pi))."""
        with self._lock:
            return self._now().pose()

    def set_pose(self, x_m: float, y_m: float, theta_rad: float) -> None:
        with self._lock:
            self._now().set_pose((x_m, y_m, theta_rad))

    def wheel_speeds_mm_s(self) -> tuple[float, float]:
        """(right, left) speeds the wheels turn at now; 0 after a stop or a safety trip."""
        with self._lock:
            return self._now().wheel_speeds_mm_s()

    def encoder_counts(self) -> tuple[int, int]:
        """(left, right) encoder counts now, 16-bit as packets 43/44 report them."""
        with self._lock:
            return self._now().encoder_counts()

    def battery_fraction(self) -> float:
        with self._lock:
            return self._now().battery_fraction()

    def set_cliff(
        self,
        left: bool = False,
        front_left: bool = False,
        front_right: bool = False,
        right: bool = False,
    ) -> None:
        """Which cliff sensors see a drop (omitted ones are clear). In Safe mode a cliff while
        driving forward trips the robot to Passive and stops the wheels."""
        with self._lock:
            self._now().set_cliff(left, front_left, front_right, right)

    def set_wheel_drop(self, left: bool = False, right: bool = False) -> None:
        """Which wheels hang down; in Safe mode any trips the robot to Passive."""
        with self._lock:
            self._now().set_wheel_drop(left, right)

    def set_bump(self, left: bool = False, right: bool = False) -> None:
        """Which bumper sides are pressed (never changes the mode)."""
        with self._lock:
            self._now().set_bump(left, right)

    @property
    def digits(self) -> str:
        with self._lock:
            return self._robot.digits

    @property
    def last_trip(self) -> str:
        """Why Safe mode last tripped ("cliff", "wheel drop"), or ""."""
        with self._lock:
            return self._robot.last_trip

    @property
    def stats(self) -> SimStats:
        with self._lock:
            return self._robot.stats

    @property
    def link_stats(self) -> LinkStats:
        with self._lock:
            return LinkStats(self._bytes_in, self._bytes_out, self._bytes_lost)

    def command_log(self) -> list[LoggedCommand]:
        """The most recent commands received, oldest first, with monotonic times (s)."""
        with self._lock:
            return list(self._robot.command_log)

    def now(self) -> float:
        """The robot's clock (s); command_log times use it."""
        return self._clock()

    # ---- fault injection -------------------------------------------------------------------

    def inject_text(self, text: str | bytes, inside_next_frame: bool = False) -> None:
        """Send unsolicited bytes (like the firmware's battery messages), now or in the middle of
        the next stream frame."""
        data = text.encode() if isinstance(text, str) else bytes(text)
        with self._lock:
            if inside_next_frame:
                self._frame_insert += data
            else:
                self._emit(data)
        self._fleet._wake()

    def drop_output_bytes(self, count: int, after: int = 0) -> None:
        """Lose count bytes of the robot's output, after letting `after` more bytes through
        (faults queue up in the order given)."""
        with self._lock:
            self._faults.append(_OutputFault(drop=True, skip=after, count=count))

    def corrupt_output_bytes(self, count: int, after: int = 0) -> None:
        """Flip bits in count bytes of the robot's output, after letting `after` bytes through."""
        with self._lock:
            self._faults.append(_OutputFault(drop=False, skip=after, count=count))

    @property
    def asleep(self) -> bool:
        with self._lock:
            return self._now().asleep

    def pulse_brc(self) -> None:
        """Pulse the BRC pin (on a real cable a modem line, where it is wired; or a person
        pressing Clean): wakes a sleeping robot and restarts its five-minute count."""
        with self._lock:
            self._robot.pulse_brc(self._clock())

    def set_brc(self, low: bool) -> None:
        """Drive the BRC pin (a `create2.BrcPin`): pulling it low is a pulse, as pulse_brc().
        A pty carries no modem lines, so a driver in this process is given this instead."""
        with self._lock:
            if low and not self._brc_low:
                self._robot.pulse_brc(self._clock())
            self._brc_low = low

    def stop_answering(self) -> None:
        """The robot hangs: it ignores every byte and sends nothing (its wheels keep turning)."""
        with self._lock:
            self._answering = False
            self._bytes_lost += len(self._out)
            self._out.clear()

    def resume_answering(self) -> None:
        with self._lock:
            self._answering = True

    def disconnect(self) -> None:
        """The serial link vanishes: the pty closes (clients get I/O errors) and the link goes.
        The robot itself keeps running."""
        self._fleet._call(self._close_pty)

    def reconnect(self) -> str:
        """A new pty for the same robot (and the link repointed to it); returns its path."""
        self._fleet._call(self._open_pty)
        self._fleet._wake()
        return self._port_path

    # ---- server-thread side ----------------------------------------------------------------

    def _open_pty(self) -> None:
        if self._master >= 0:
            return
        master, slave = pty.openpty()
        _make_raw(slave)
        os.set_blocking(master, False)
        port_path = os.ttyname(slave)
        if self._link is not None:
            try:
                _point_link(self._link, port_path)
            except OSError:
                os.close(master)
                os.close(slave)
                raise
        with self._lock:
            self._master, self._slave, self._port_path = master, slave, port_path

    def _close_pty(self) -> None:
        if self._master < 0:
            return
        if self._link is not None and _links_to(self._link, self._port_path):
            self._link.unlink()
        with self._lock:
            os.close(self._master)
            os.close(self._slave)
            self._master = self._slave = -1
            self._bytes_lost += len(self._out)
            self._out.clear()

    def _next_due(self) -> float:
        with self._lock:
            return self._robot.next_frame_time()

    def _has_output(self) -> bool:
        return bool(self._out)

    def _on_readable(self) -> None:
        try:
            data = os.read(self._master, 4096)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:
            return  # no slave open at the moment: nothing to read
        now = self._clock()
        with self._lock:
            self._bytes_in += len(data)
            if self._answering and data:
                reply = self._robot.receive(data, now)
                if reply:
                    self._emit(reply)

    def _on_timer(self, now: float) -> None:
        with self._lock:
            frame = self._robot.tick(now)
            if not frame or not self._answering:
                return
            if self._frame_insert:
                middle = len(frame) // 2
                frame = frame[:middle] + self._frame_insert + frame[middle:]
                self._frame_insert = b""
            self._emit(frame)

    def _emit(self, data: bytes) -> None:
        """Queue output through the fault filters (lock held)."""
        if self._master < 0:
            self._bytes_lost += len(data)
            return
        if self._faults:
            data = self._apply_faults(data)
        room = MAX_UNREAD_OUTPUT_BYTES - len(self._out)
        self._bytes_lost += max(0, len(data) - room)
        self._out += data[: max(0, room)]

    def _apply_faults(self, data: bytes) -> bytes:
        damaged = bytearray()
        position = 0
        while position < len(data) and self._faults:
            fault = self._faults[0]
            if fault.skip:
                passed = min(fault.skip, len(data) - position)
                damaged += data[position : position + passed]
                fault.skip -= passed
                position += passed
                continue
            hit = min(fault.count, len(data) - position)
            if fault.drop:
                self._bytes_lost += hit
            else:
                damaged += bytes(b ^ CORRUPTION_MASK for b in data[position : position + hit])
            fault.count -= hit
            position += hit
            if fault.count == 0:
                self._faults.pop(0)
        return bytes(damaged + data[position:])

    def _flush(self) -> None:
        with self._lock:
            if not self._out or self._master < 0:
                return
            try:
                written = os.write(self._master, self._out)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self._bytes_lost += len(self._out)
                self._out.clear()
                return
            self._bytes_out += written
            del self._out[:written]


def _make_raw(fd: int) -> None:
    """Raw 8N1 at 115200: no echo, no line editing, no CR/LF or XON/XOFF translation, so every
    byte passes untouched both ways."""
    attrs = termios.tcgetattr(fd)
    attrs[0] = 0  # iflag
    attrs[1] = 0  # oflag
    attrs[2] = (attrs[2] & ~(termios.CSIZE | termios.PARENB | termios.CSTOPB)) | (
        termios.CS8 | termios.CREAD | termios.CLOCAL
    )
    attrs[3] = 0  # lflag
    attrs[4] = attrs[5] = termios.B115200
    attrs[6][termios.VMIN] = 1
    attrs[6][termios.VTIME] = 0
    termios.tcsetattr(fd, termios.TCSANOW, attrs)


def _point_link(link: Path, target: str) -> None:
    """Make link a symlink to target, atomically; refuse to replace anything but a symlink."""
    if os.path.lexists(link) and not link.is_symlink():
        raise FileExistsError(f"{link} exists and is not a symlink")
    staging = link.with_name(f".{link.name}.{os.getpid()}.{threading.get_ident()}")
    os.symlink(target, staging)
    os.replace(staging, link)


def _links_to(link: Path, target: str) -> bool:
    try:
        return os.readlink(link) == target
    except OSError:
        return False
