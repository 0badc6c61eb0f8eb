"""The safety interlock in the actuator path: hazards at the arm tip hold the motors.

Pure logic (no clock reads, no asyncio): the motor task feeds it every floor, ceiling,
bumper and arm-angle sample as it arrives and asks it about every velocity it commands.
It does not wait for planning, and it knows nothing of the map: what it sees at the arm
tip is all it trusts.

**Hazards.** Each sample of a safety sensor is classified (``floor_hazard``,
``ceiling_hazard``, ``bumper_hazard``): "" when clear, else what is wrong. Doubt is a
hazard: a reading that cannot be true (a floor far from where it should be, a sensor
status that is not "valid", a ceiling sensor with no signal) stops like a real one.

- floor: no target (a hole), a status other than valid, or a range more than
  ``floor_tolerance_m`` from the sensor's height above a flat floor (a drop, a floor
  obstacle too tall to climb, or nonsense);
- ceiling: anything nearer than ``ceiling_hazard_below_m``. The Sharp sensor's curve folds
  back below its 4 cm minimum (a bar 1-4 cm above the sensor reads as 4-16 cm), so a
  reading is ambiguous between "a bar this far" and "a bar much nearer". The lowest duct
  ceiling (0.15 m, the design card) minus the noise margin bounds what a real ceiling can
  read, so anything below that is taken as a bar (stop on doubt): a folded reading of a
  bar lower than the robot's top is caught whenever it folds to below that bound, and only
  the nearest bars (folding to far readings) are left to the bumper, which touches them
  first anyway. A reading outside the band (``range_m`` None) is judged by its voltage:
  above the far-limit voltage it is too close (a bar right above the sensor), near zero
  it is no signal at all (a broken wire): both hazards;
- bumper: either switch pressed.

**Where.** A hazard is where the arm tip was when its sample was taken: the tip position
in base_link from the arm angle (the servo's estimate, moved on towards its target at the
servo's rate to the sample's stamp). Without a fresh, plausible arm angle the hazard is
taken to be at the front edge, straight ahead (the nearest the tip can be), and any
clear sample taken where the tip is known speaks for it.

**Latching and hysteresis.** The first hazard sample of a sensor latches it (a *stop*);
later hazard samples keep it, its point moving to the nearest place (to base_link) it
was seen. It is *released* only after ``clear_samples`` consecutive clear samples of
that sensor taken with the tip as far ahead (x in base_link, within
``reach_tolerance_m`` either way) as the farthest place it was seen. A clear sample
taken with the tip elsewhere says nothing about the hazard and neither counts nor
resets: nearer the robot (the arm swinging to the side of its sweep, or retracted for a
turn) it has not looked that far; beyond it, it has gone past what it touched (a real
arm is held by a bar; the twin's thin bars let it swing through). So the arm swinging
off a hole or a bar never releases it; backing away (the tip then reads floor, or
nothing, short of the hazard) or a false alarm (the tip reads clear where it was) does.
A contact at one side of the sweep (a wall) is released by turning away from it.

**What is allowed while a hazard is latched: motion away from it.** With p the latched
point and the guarded points g (the support points, wheels and casters, for a floor
hazard: a body over a hole is harmless, a wheel is not; the footprint's corners for a
bar or a contact), a body velocity (v, w) moves a guarded point g towards p at the rate
``-(d/dt)|p - g|^2 / 2 = v (px - gx) - w (gy px - gx py)`` (p is fixed in the world, so
in base_link it moves by (-v + w py, -w px)). Allowed are:

1. standing still;
2. *backing away*: v < 0 with no guarded point approaching p (the rate above <= 0 at every
   guarded point; it is linear in the point, so the corners of the footprint stand for
   all of it). Straight backing always qualifies (every hazard is ahead of the front
   edge); a backing turn qualifies up to a turn rate proportional to the speed;
3. *turning in place* (v = 0): only if p lies beyond the circle the guarded points sweep
   while turning (their largest distance from base_link), plus ``turn_margin_m``: a turn
   then cannot bring them to it. This is the turn the arm is retracted for. The arm itself
   is not guarded (it is the sensor; its switches are what touched).

Forward motion is refused while anything is latched, and also while the arm does not
lead: without a fresh arm angle, or with the arm beyond its sweep (retracted for a turn),
the floor ahead of the wheels is not being watched.

Every allowed set above is closed under scaling towards zero, so the motor task can ramp
up to an allowed command through allowed velocities (``limit`` clips what the ramp gives).

**Not covered.** The latched point is not carried along with the robot's motion (the
interlock has no odometry): after a turn in place it is released by the tip reading
clear where the hazard was, not tracked. A sensor stuck on a plausible value cannot be
told from a true one. The arm sweeps its path once a second: what lies between two
passes of the tip (a wall met at a shallow angle, a hole narrower than the sweep's
spacing) is found late or by the body.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt

from drivers.bumper import BumperState
from drivers.ceiling import CeilingRange
from drivers.ceiling.trinket import CURVE_CM, CURVE_EXPONENT, VALID_MAX_CM
from drivers.floor import FloorRange
from drivers.servo import ServoState
from drivers.spec import RobotSpec

from .motion import BodyVelocity

FloatArray = npt.NDArray[np.float64]
Source = Literal["floor", "ceiling", "bumper"]
SOURCES: tuple[Source, ...] = ("floor", "ceiling", "bumper")

#: The VL6180X's valid status code.
FLOOR_STATUS_VALID = 0
#: Floor readings this much beyond the climbable height from nominal are a hazard
#: (the sensor's noise is about 2 mm).
FLOOR_NOISE_MARGIN_M = 0.005
#: The lowest duct the robot is built for (design card: 0.15 to 0.40 m high).
MIN_DUCT_HEIGHT_M = 0.15
#: Ceiling readings below the lowest duct's ceiling by more than this are a bar (the
#: Sharp sensor's noise is about 5 mm).
CEILING_NOISE_MARGIN_M = 0.015
#: A bar this much above the robot's top is still a hazard (the sensor is noisy).
CEILING_CLEARANCE_MARGIN_M = 0.005
#: A reading outside the band is "beyond the far limit" up to this factor over the far
#: limit's voltage (ADC steps, noise); above it, it is too close (or folded back).
CEILING_FAR_V_FACTOR = 1.1
#: Below this the Sharp sensor is not answering (it outputs about 0.3 V even at 80 cm).
CEILING_MIN_SIGNAL_V = 0.1
#: Consecutive informative clear samples that release a latched hazard, per sensor:
#: 0.1 s of floor or bumper samples at 50 Hz, 0.15 s of ceiling samples at 20 Hz.
CLEAR_SAMPLES: dict[Source, int] = {"floor": 5, "ceiling": 3, "bumper": 5}
#: A clear sample counts when the tip is this near (in x) the farthest hazard sample.
REACH_TOLERANCE_M = 0.005
#: Turning in place needs the hazard this far beyond the circle the guarded points sweep.
TURN_MARGIN_M = 0.01
#: The arm may be this much beyond its sweep amplitude and still lead.
SWEEP_TOLERANCE_RAD = 0.1
#: An arm angle estimate older than this many servo periods is unknown.
ARM_MAX_PERIODS = 3.0
#: An arm angle beyond this is nonsense (the servo's range is +-90 degrees).
ARM_PLAUSIBLE_RAD = math.pi / 2 + 0.05
#: Velocities within this of the command the motor task asked about are the same one.
SAME_VELOCITY = 1e-9


# --------------------------------------------------------------------------- classification


def floor_hazard(sample: FloorRange, nominal_m: float, tolerance_m: float) -> str:
    """What is wrong with a floor reading ("" when it shows flat floor)."""
    if sample.range_m is None:
        return f"hole (floor sensor: no target, status {sample.status})"
    if sample.status != FLOOR_STATUS_VALID:
        return f"doubtful floor reading (floor sensor status {sample.status})"
    range_m = sample.range_m
    if not math.isfinite(range_m):
        return f"implausible floor reading ({range_m})"
    reading = f"floor {range_m:.3f} m below the sensor, not {nominal_m:.3f}"
    if range_m > nominal_m + tolerance_m:
        return f"floor drops away ({reading})"
    if range_m < nominal_m - tolerance_m:
        return f"floor obstacle too tall ({reading})"
    return ""


def ceiling_hazard(
    sample: CeilingRange, hazard_below_m: float, far_v: float, min_signal_v: float
) -> str:
    """What is wrong with a ceiling reading ("" when the ceiling is high enough)."""
    range_m = sample.range_m
    if range_m is not None:
        if not math.isfinite(range_m):
            return f"implausible ceiling reading ({range_m})"
        if range_m < hazard_below_m:
            return f"low bar (ceiling sensor {range_m:.3f} m, a bar below the robot's top)"
        return ""
    raw_v = sample.raw_v
    if not math.isfinite(raw_v) or raw_v < min_signal_v:
        return f"no signal from the ceiling sensor ({raw_v:.2f} V)"
    if raw_v > far_v * CEILING_FAR_V_FACTOR:
        return f"low bar (ceiling sensor too close to range, {raw_v:.2f} V)"
    return ""  # beyond the far limit: a tall duct


def bumper_hazard(sample: BumperState) -> str:
    """What the arm's switches say ("" when neither is pressed)."""
    if not sample.pressed:
        return ""
    left, right = sample.switches
    which = "both switches" if left and right else ("left switch" if left else "right switch")
    return f"contact ({which} pressed)"


# --------------------------------------------------------------------------- geometry


def approach_rates(
    point_xy: tuple[float, float], guarded_xy: FloatArray, velocity: BodyVelocity
) -> FloatArray:
    """How fast each guarded point (N, 2) closes on ``point_xy`` (base_link) at ``velocity``.

    ``-(d/dt)|p - g|^2 / 2``: positive while the point gets nearer (in m^2/s).
    """
    px, py = point_xy
    gx, gy = guarded_xy[:, 0], guarded_xy[:, 1]
    return np.asarray(
        velocity.v_m_s * (px - gx) - velocity.w_rad_s * (gy * px - gx * py), dtype=np.float64
    )


def backing_turn_bounds(
    point_xy: tuple[float, float], guarded_xy: FloatArray, v_m_s: float
) -> tuple[float, float]:
    """The turn rates (lo, hi) at which backing at ``v_m_s`` approaches no guarded point
    (N, 2); lo > hi when no turn rate does.

    Backing alone opens each distance at ``recede = -v (px - gx)``; a turn adds
    ``w * (gy px - gx py)``; the sum must stay >= 0 at every guarded point.
    """
    px, py = point_xy
    gx, gy = guarded_xy[:, 0], guarded_xy[:, 1]
    recede = -v_m_s * (px - gx)
    per_w = gy * px - gx * py
    tiny = 1e-12
    if np.any((np.abs(per_w) <= tiny) & (recede < 0.0)):
        return 1.0, -1.0
    opens_left, opens_right = per_w > tiny, per_w < -tiny
    lo = float(np.max(-recede[opens_left] / per_w[opens_left], initial=-math.inf))
    hi = float(np.min(-recede[opens_right] / per_w[opens_right], initial=math.inf))
    return lo, hi


# --------------------------------------------------------------------------- the interlock


@dataclass(frozen=True, slots=True)
class InterlockConfig:
    """The geometry and thresholds of the interlock (from the robot's spec)."""

    front_m: float  # axle centre to the arm's pivot (the front edge)
    arm_length_m: float
    sweep_half_angle_rad: float
    servo_rate_rad_s: float
    arm_max_age_s: float  # an arm estimate older than this is unknown
    footprint_xy: tuple[tuple[float, float], ...]  # body corners in base_link
    support_xy: tuple[tuple[float, float], ...]  # drive wheels and casters in base_link
    floor_nominal_m: float  # floor sensor reading over a flat floor
    floor_tolerance_m: float
    ceiling_hazard_below_m: float
    ceiling_far_v: float  # the ceiling sensor's output at its far limit
    ceiling_min_signal_v: float = CEILING_MIN_SIGNAL_V
    clear_samples: dict[Source, int] = field(default_factory=lambda: dict(CLEAR_SAMPLES))
    reach_tolerance_m: float = REACH_TOLERANCE_M
    turn_margin_m: float = TURN_MARGIN_M

    def __post_init__(self) -> None:
        if not (self.front_m > 0.0 and self.arm_length_m > 0.0 and self.servo_rate_rad_s > 0.0):
            raise ValueError("interlock: front_m, arm_length_m, servo_rate_rad_s must be > 0")
        if len(self.footprint_xy) < 3 or not self.support_xy:
            raise ValueError("interlock: need a footprint (>= 3 corners) and support points")
        if self.floor_tolerance_m <= 0.0 or self.ceiling_hazard_below_m <= 0.0:
            raise ValueError("interlock: floor_tolerance_m, ceiling_hazard_below_m must be > 0")
        if set(self.clear_samples) != set(SOURCES) or min(self.clear_samples.values()) < 1:
            raise ValueError(f"interlock: clear_samples needs a count >= 1 for each of {SOURCES}")
        if any(x >= self.front_m + 1e-9 for x, _ in (*self.footprint_xy, *self.support_xy)):
            raise ValueError("interlock: the footprint must lie behind the arm's pivot")

    @classmethod
    def from_spec(cls, spec: RobotSpec) -> InterlockConfig:
        body, arm = spec.body, spec.arm
        half_w = body.width_m / 2.0
        half_base = spec.drive.wheel_base_m / 2.0
        to_top_m = body.height_m - arm.ceiling_sensor_height_m + CEILING_CLEARANCE_MARGIN_M
        to_lowest_duct_m = MIN_DUCT_HEIGHT_M - arm.ceiling_sensor_height_m - CEILING_NOISE_MARGIN_M
        return cls(
            front_m=body.front_m,
            arm_length_m=arm.length_m,
            sweep_half_angle_rad=arm.sweep_half_angle_rad,
            servo_rate_rad_s=arm.servo_rate_rad_s,
            arm_max_age_s=ARM_MAX_PERIODS / spec.rates.servo_hz,
            footprint_xy=(
                (body.front_m, half_w),
                (body.front_m, -half_w),
                (-body.rear_m, -half_w),
                (-body.rear_m, half_w),
            ),
            support_xy=((0.0, half_base), (0.0, -half_base), *body.casters_m),
            floor_nominal_m=arm.floor_sensor_height_m,
            floor_tolerance_m=body.climb_height_m + FLOOR_NOISE_MARGIN_M,
            ceiling_hazard_below_m=max(to_top_m, to_lowest_duct_m),
            ceiling_far_v=(VALID_MAX_CM / CURVE_CM) ** (1.0 / CURVE_EXPONENT),
        )

    def tip_xy(self, angle_rad: float) -> tuple[float, float]:
        """The arm tip in base_link for an arm angle (0 ahead, positive to the left)."""
        return (
            self.front_m + self.arm_length_m * math.cos(angle_rad),
            self.arm_length_m * math.sin(angle_rad),
        )


@dataclass(frozen=True, slots=True)
class Transition:
    """A latch that trips (``"stop"``) or releases (``"release"``), with why."""

    kind: Literal["stop", "release"]
    source: Source
    reason: str
    stamp_s: float


@dataclass(slots=True)
class _Latch:
    hazard: str  # what the sensor said
    point_xy: tuple[float, float]  # nearest place it was seen, base_link
    reach_x_m: float | None  # how far ahead it was seen at the farthest (None: unknown)
    since_s: float
    clear_count: int = 0

    def describe(self) -> str:
        x, y = self.point_xy
        return f"{self.hazard} at the arm tip ({x:+.2f}, {y:+.2f}) m"


class Interlock:
    """Latched hazards and the velocities they allow (see the module docstring)."""

    def __init__(self, config: InterlockConfig) -> None:
        self.config = config
        self._latches: dict[Source, _Latch] = {}
        self._arm: ServoState | None = None
        self._arm_doubt = "no arm angle yet"
        self._footprint = np.array(config.footprint_xy, dtype=np.float64)
        self._support = np.array(config.support_xy, dtype=np.float64)
        self._floor_radius_m = float(np.hypot(*self._support.T).max())
        self._body_radius_m = float(np.hypot(*self._footprint.T).max())

    # ------------------------------------------------------------------ samples

    def arm(self, sample: ServoState) -> None:
        """An arm angle estimate from the servo."""
        angle, target = sample.angle_rad, sample.target_rad
        if all(math.isfinite(a) and abs(a) <= ARM_PLAUSIBLE_RAD for a in (angle, target)):
            self._arm = sample
        else:
            self._arm = None
            self._arm_doubt = f"implausible arm angle {angle:.2f} rad"

    def floor(self, sample: FloorRange) -> Transition | None:
        config = self.config
        why = floor_hazard(sample, config.floor_nominal_m, config.floor_tolerance_m)
        return self._observe("floor", why, sample.stamp_s)

    def ceiling(self, sample: CeilingRange) -> Transition | None:
        config = self.config
        why = ceiling_hazard(
            sample, config.ceiling_hazard_below_m, config.ceiling_far_v, config.ceiling_min_signal_v
        )
        return self._observe("ceiling", why, sample.stamp_s)

    def bumper(self, sample: BumperState) -> Transition | None:
        return self._observe("bumper", bumper_hazard(sample), sample.stamp_s)

    def _observe(self, source: Source, why: str, stamp_s: float) -> Transition | None:
        config = self.config
        angle = self.arm_angle_at(stamp_s)
        tip = None if angle is None else config.tip_xy(angle)
        latch = self._latches.get(source)
        if why:
            point = tip if tip is not None else (config.front_m, 0.0)
            reach_x_m = None if tip is None else tip[0]
            if latch is None:
                latch = self._latches[source] = _Latch(why, point, reach_x_m, stamp_s)
                return Transition("stop", source, latch.describe(), stamp_s)
            latch.clear_count = 0
            if math.hypot(*point) < math.hypot(*latch.point_xy):
                latch.hazard, latch.point_xy = why, point
            if reach_x_m is not None:
                latch.reach_x_m = max(latch.reach_x_m or -math.inf, reach_x_m)
            return None
        if latch is None or tip is None:
            return None
        reach = latch.reach_x_m
        if reach is not None and abs(tip[0] - reach) > config.reach_tolerance_m:
            return None  # the tip is not looking where the hazard was
        latch.clear_count += 1
        if latch.clear_count < config.clear_samples[source]:
            return None
        del self._latches[source]
        return Transition(
            "release",
            source,
            f"{source} clear for {latch.clear_count} samples where it read: {latch.describe()}",
            stamp_s,
        )

    # ------------------------------------------------------------------ state

    @property
    def latched(self) -> tuple[Source, ...]:
        return tuple(self._latches)

    def hazards(self) -> str:
        """The latched hazards, described ("" when none)."""
        return "; ".join(f"{s}: {latch.describe()}" for s, latch in self._latches.items())

    def arm_angle_at(self, t_s: float) -> float | None:
        """The arm angle at ``t_s`` from the last estimate moved on towards its target,
        or None when there is no fresh plausible estimate."""
        arm = self._arm
        if arm is None or abs(t_s - arm.stamp_s) > self.config.arm_max_age_s:
            return None
        step = self.config.servo_rate_rad_s * max(t_s - arm.stamp_s, 0.0)
        return arm.angle_rad + max(-step, min(step, arm.target_rad - arm.angle_rad))

    def _arm_refusal(self, now_s: float) -> str:
        """Why the arm does not lead ("" when it sweeps ahead of the wheels)."""
        angle = self.arm_angle_at(now_s)
        if angle is None:
            doubt = self._arm_doubt if self._arm is None else "arm angle estimate too old"
            return f"{doubt}: the floor ahead is not watched"
        sweep = self.config.sweep_half_angle_rad
        if abs(angle) > sweep + SWEEP_TOLERANCE_RAD:
            return (
                f"arm at {angle:+.2f} rad, beyond its +-{sweep:.2f} rad sweep (retracted): "
                "the floor ahead is not watched"
            )
        return ""

    # ------------------------------------------------------------------ velocities

    def _guarded(self, source: Source) -> tuple[FloatArray, float]:
        if source == "floor":
            return self._support, self._floor_radius_m
        return self._footprint, self._body_radius_m

    def limit(self, velocity: BodyVelocity, now_s: float) -> BodyVelocity:
        """The nearest allowed velocity: forward refused while anything is latched or the
        arm does not lead; backing turns clipped; turning in place only clear of hazards."""
        v, w = velocity.v_m_s, velocity.w_rad_s
        if v > 0.0 and (self._latches or self._arm_refusal(now_s)):
            v = 0.0
        if not self._latches:
            return BodyVelocity(v, w)
        if v < 0.0:
            lo, hi = -math.inf, math.inf
            for source, latch in self._latches.items():
                guarded, _ = self._guarded(source)
                a, b = backing_turn_bounds(latch.point_xy, guarded, v)
                lo, hi = max(lo, a), min(hi, b)
            if lo <= hi:
                return BodyVelocity(v, min(max(w, lo), hi))
            v = 0.0
        if w != 0.0 and not self._turn_clear():
            w = 0.0
        return BodyVelocity(v, w)

    def _turn_clear(self) -> bool:
        margin = self.config.turn_margin_m
        for source, latch in self._latches.items():
            _, radius_m = self._guarded(source)
            if math.hypot(*latch.point_xy) < radius_m + margin:
                return False
        return True

    def judge(self, command: BodyVelocity, now_s: float) -> str:
        """Why ``command`` is refused ("" when it is allowed as it is)."""
        allowed = self.limit(command, now_s)
        if (
            abs(allowed.v_m_s - command.v_m_s) <= SAME_VELOCITY
            and abs(allowed.w_rad_s - command.w_rad_s) <= SAME_VELOCITY
        ):
            return ""
        hazards = self.hazards()
        if command.v_m_s > 0.0:
            return f"forward motion refused: {hazards or self._arm_refusal(now_s)}"
        if command.v_m_s < 0.0 and allowed.v_m_s < 0.0:
            return (
                f"backing turn too sharp ({command.w_rad_s:+.2f} rad/s, at most "
                f"{allowed.w_rad_s:+.2f} at this speed): {hazards}"
            )
        if command.v_m_s < 0.0:
            return f"backing refused (it approaches the hazard): {hazards}"
        return f"turning in place refused (hazard within the turning body's reach): {hazards}"
