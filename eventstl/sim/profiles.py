"""World profiles: how far the simulated world is from ideal, one set of knobs for both simulators.

A profile says how the Create 2 wheels respond (motor lag, acceleration limit, slip, speed noise,
speed quantisation), how the Create 2 differs from its nominal model as users measure it (turns
over-counted by odometry, ground speed below the command, sensor-frame spacing), how motion
capture behaves (rate, latency, noise, dropout bursts), the network (latency, jitter, loss on
plan, event and state messages), per-robot clock offsets, control ticks that overrun (`sim
--fast`), and the seed of every random draw.
`ideal` is the exact world (every knob off); `realistic` and `harsh` are built in, and a YAML
file may start from one of them (`base: realistic`) and override single knobs. The values of
`realistic` and where each comes from are in docs/world-profiles.md.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from yaml.nodes import Node

from eventstl.geometry import CREATE2_MAX_WHEEL_SPEED_M_S
from eventstl.onboard.margins import PoseErrorBounds
from eventstl.spec.errors import MissionError
from eventstl.spec.mission import _compose, _Reader


def _knob(default: float, low: float, high: float, doc: str) -> Any:
    """A numeric knob with its allowed range [low, high] and a one-line meaning (with unit)."""
    return field(default=default, metadata={"range": (low, high), "doc": doc})


@dataclass(frozen=True)
class WheelProfile:
    """The Create 2's wheels: how the true wheel speed follows the commanded one."""

    motor_lag_s: float = _knob(0.0, 0.0, 5.0, "first-order time constant of each wheel, s")
    accel_limit_m_s2: float = _knob(0.0, 0.0, 100.0,
                                    "largest wheel acceleration, m/s^2 (0: unlimited)")
    slip_fraction: float = _knob(0.0, 0.0, 0.9, "fraction of wheel travel lost to the ground")
    speed_noise_mm_s: float = _knob(0.0, 0.0, 200.0,
                                    "Gaussian wheel-speed noise std, mm/s, redrawn every 15 ms")
    speed_step_mm_s: float = _knob(0.0, 0.0, 100.0,
                                   "commanded speed quantisation of the firmware, mm/s (0: none)")


@dataclass(frozen=True)
class CreateProfile:
    """The Create 2 as its users measure it, against its nominal model."""

    turn_overcount: float = _knob(1.0, 0.5, 2.0,
                                  "wheel-measured turn / true turn (420/360 = 1.167)")
    speed_scale: float = _knob(1.0, 0.1, 1.0, "true ground speed / commanded speed")
    frame_spacing_min_s: float = _knob(0.015, 0.001, 1.0, "shortest sensor-frame spacing, s")
    frame_spacing_max_s: float = _knob(0.015, 0.001, 1.0, "longest sensor-frame spacing, s")


@dataclass(frozen=True)
class MocapProfile:
    """Motion capture: the pose source of `--pose mocap`."""

    rate_hz: float = _knob(50.0, 1.0, 1000.0, "frames per second")
    latency_s: float = _knob(0.0, 0.0, 2.0, "capture to delivery, s")
    position_noise_m: float = _knob(0.0, 0.0, 1.0, "Gaussian position noise std per axis, m")
    heading_noise_rad: float = _knob(0.0, 0.0, 1.0, "Gaussian heading noise std, rad")
    dropout_probability: float = _knob(0.0, 0.0, 0.9, "chance a frame starts a dropout burst")
    dropout_burst_frames: float = _knob(1.0, 1.0, 1000.0, "mean frames lost per burst")


@dataclass(frozen=True)
class NetworkProfile:
    """The network between base station and robots, for plan, event and state messages."""

    latency_s: float = _knob(0.0, 0.0, 5.0, "one-way delivery delay, s")
    jitter_s: float = _knob(0.0, 0.0, 5.0, "extra delay, uniform in [0, jitter], s")
    loss: float = _knob(0.0, 0.0, 0.9, "chance a message is lost")


@dataclass(frozen=True)
class ClockProfile:
    """Robot clocks against the base station's."""

    offset_s: float = _knob(0.0, 0.0, 5.0,
                            "each robot's offset is drawn uniform in [-offset, offset], s")


@dataclass(frozen=True)
class TimingProfile:
    """A robot computer's control loop under load (`sim --fast` only: the full stack's loop
    overruns for real, on the machine it runs on)."""

    overrun_probability: float = _knob(0.0, 0.0, 0.9, "chance a control tick overruns")
    overrun_s: float = _knob(0.0, 0.0, 5.0, "how late an overrunning tick's command takes "
                                            "effect, s (whole control periods, at least one)")


@dataclass(frozen=True)
class WorldProfile:
    """Every knob of the simulated world; the default is the ideal world."""

    name: str = "ideal"
    seed: int = 0
    wheels: WheelProfile = field(default_factory=WheelProfile)
    create: CreateProfile = field(default_factory=CreateProfile)
    mocap: MocapProfile = field(default_factory=MocapProfile)
    network: NetworkProfile = field(default_factory=NetworkProfile)
    clocks: ClockProfile = field(default_factory=ClockProfile)
    timing: TimingProfile = field(default_factory=TimingProfile)

    def with_seed(self, seed: int) -> WorldProfile:
        return dataclasses.replace(self, seed=seed)

    @property
    def position_noise_bound_m(self) -> float:
        """Three sigma of the mocap position noise over both axes, m: the error of a fix of a
        robot standing still, what a goal must be reached by."""
        return 0.0 if self.is_ideal else 3.0 * math.sqrt(2.0) * self.mocap.position_noise_m

    @property
    def pose_error_bound_m(self) -> float:
        """A bound on the position error of a moving robot's pose as the others see it, m: the
        noise bound plus what a robot at full speed (0.5 m/s) covers while its pose is stale
        beyond the latency that prediction removes (a frame period, one mean dropout burst,
        the network jitter); what separations are kept by."""
        burst = self.mocap.dropout_burst_frames if self.mocap.dropout_probability > 0 else 0.0
        stale_s = (burst + 1.0) / self.mocap.rate_hz + self.network.jitter_s
        moving_m = 0.0 if self.is_ideal else CREATE2_MAX_WHEEL_SPEED_M_S * stale_s
        return self.position_noise_bound_m + moving_m

    @property
    def pose_error_bounds(self) -> PoseErrorBounds:
        """The bounds the controllers keep their margins by in this world."""
        return PoseErrorBounds(self.position_noise_bound_m, self.pose_error_bound_m)

    @property
    def is_ideal(self) -> bool:
        """Every knob off (the seed and the mocap rate aside): the simulators run exactly."""
        ideal = WorldProfile()
        return (self.wheels, self.create, self.network, self.clocks, self.timing) == (
            ideal.wheels, ideal.create, ideal.network, ideal.clocks, ideal.timing
        ) and dataclasses.replace(
            self.mocap, rate_hz=ideal.mocap.rate_hz) == ideal.mocap

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


SECTIONS: dict[str, type] = {
    "wheels": WheelProfile, "create": CreateProfile, "mocap": MocapProfile,
    "network": NetworkProfile, "clocks": ClockProfile, "timing": TimingProfile,
}

IDEAL = WorldProfile()
REALISTIC = WorldProfile(
    name="realistic",
    wheels=WheelProfile(motor_lag_s=0.1, accel_limit_m_s2=1.0, slip_fraction=0.03,
                        speed_noise_mm_s=10.0, speed_step_mm_s=0.0),
    create=CreateProfile(turn_overcount=1.05, speed_scale=0.95, frame_spacing_min_s=0.003,
                         frame_spacing_max_s=0.08),
    mocap=MocapProfile(rate_hz=100.0, latency_s=0.02, position_noise_m=0.002,
                       heading_noise_rad=0.01, dropout_probability=0.01,
                       dropout_burst_frames=5.0),
    network=NetworkProfile(latency_s=0.005, jitter_s=0.02, loss=0.01),
    clocks=ClockProfile(offset_s=0.005),
)
HARSH = WorldProfile(
    name="harsh",
    wheels=WheelProfile(motor_lag_s=0.25, accel_limit_m_s2=0.5, slip_fraction=0.1,
                        speed_noise_mm_s=30.0, speed_step_mm_s=28.5),
    create=CreateProfile(turn_overcount=420.0 / 360.0, speed_scale=0.7,
                         frame_spacing_min_s=0.003, frame_spacing_max_s=0.08),
    mocap=MocapProfile(rate_hz=30.0, latency_s=0.1, position_noise_m=0.01,
                       heading_noise_rad=0.03, dropout_probability=0.05,
                       dropout_burst_frames=15.0),
    network=NetworkProfile(latency_s=0.05, jitter_s=0.1, loss=0.05),
    clocks=ClockProfile(offset_s=0.05),
)
BUILT_IN: dict[str, WorldProfile] = {profile.name: profile
                                     for profile in (IDEAL, REALISTIC, HARSH)}


def resolve_profile(name_or_path: str, seed: int | None = None) -> WorldProfile:
    """A built-in profile by name, or a profile file; `seed` (when given) replaces its seed."""
    if name_or_path in BUILT_IN:
        profile = BUILT_IN[name_or_path]
    elif name_or_path.endswith((".yaml", ".yml")):
        profile = load_profile(name_or_path)
    else:
        raise MissionError(f"--world {name_or_path!r}: expected one of "
                           f"{', '.join(BUILT_IN)} or a FILE.yaml")
    return profile if seed is None else profile.with_seed(seed)


def load_profile(path: str | Path) -> WorldProfile:
    """Read a profile file; every bad key or value is a MissionError at its file:line:col."""
    path_text = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as failure:
        reason = getattr(failure, "strerror", None) or "not UTF-8 text"
        raise MissionError(f"cannot read world profile: {reason}", path_text) from None
    return parse_profile_text(text, path_text)


def parse_profile_text(text: str, path: str = "<string>") -> WorldProfile:
    """Validate profile text: `base` (a built-in name), `seed` and the sections of knobs."""
    root = _compose(text, path)
    reader = _Reader(text, path)
    entries = reader.mapping(root, "the world profile", ("base", "seed", *SECTIONS))
    profile = IDEAL
    if "base" in entries:
        node = entries["base"][1]
        base = reader.text_value(node, "base")
        if base not in BUILT_IN:
            raise reader.error(node, f"base must be one of {', '.join(BUILT_IN)}, got {base!r}")
        profile = BUILT_IN[base]
    changes: dict[str, Any] = {"name": Path(path).stem}
    if "seed" in entries:
        node = entries["seed"][1]
        seed = reader.scalar(node, "seed")
        if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32:
            raise reader.error(node, "seed must be an integer in [0, 2^32)")
        changes["seed"] = seed
    for section, kind in SECTIONS.items():
        if section in entries:
            changes[section] = _read_section(reader, entries[section][1], section, kind,
                                             getattr(profile, section))
    result = dataclasses.replace(profile, **changes)
    spacing = result.create
    if spacing.frame_spacing_min_s > spacing.frame_spacing_max_s:
        raise MissionError("create.frame_spacing_min_s must not exceed frame_spacing_max_s",
                           path, root.start_mark.line + 1, root.start_mark.column + 1)
    return result


def _read_section(reader: _Reader, node: Node, section: str, kind: type, current: Any) -> Any:
    knobs = {knob.name: knob for knob in dataclasses.fields(kind)}
    entries = reader.mapping(node, section, tuple(knobs))
    values = {}
    for name, (_, value_node) in entries.items():
        what = f"{section}.{name}"
        value = reader.number(value_node, what)
        low, high = knobs[name].metadata["range"]
        if not low <= value <= high:
            raise reader.error(value_node, f"{what} must be in [{low:g}, {high:g}] "
                               f"({knobs[name].metadata['doc']}), got {value:g}")
        values[name] = value
    return dataclasses.replace(current, **values)
