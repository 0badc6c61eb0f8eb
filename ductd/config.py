"""Configuration: ``configs/robot.toml`` and ``configs/sim.toml`` as pydantic models.

Loaded once in ``main()`` and passed down. A bad file fails before anything starts, with
one message naming the file, the key path and the reason (:class:`ConfigError`).
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Literal, TypeVar

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from drivers.sim.config import SimConfig
from drivers.spec import ArmSpec, BatterySpec, BodySpec, DriveSpec, LaserSpec, RatesSpec, RobotSpec
from drivers.wiring import Wiring

from .fusion.config import FusionConfig
from .video.config import VideoConfig

#: The folder of the bundled configuration (``configs/`` at the project root).
CONFIG_DIR = Path(__file__).resolve().parent.parent / "configs"


class ConfigError(Exception):
    """A configuration file is unusable: ``file: key.path: reason``."""

    def __init__(self, source: Path | str, key: str, reason: str) -> None:
        self.source = str(source)
        self.key = key
        self.reason = reason
        where = f": {key}" if key else ""
        super().__init__(f"{source}{where}: {reason}")


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class LimitsConfig(_Model):
    """Motion limits enforced by the motor task, whatever the caller asks."""

    max_speed_m_s: float = Field(0.10, gt=0.0, le=0.10, description="peak forward speed")
    max_turn_rate_rad_s: float = Field(1.0, gt=0.0, le=3.0, description="peak turn rate")
    max_accel_m_s2: float = Field(0.25, gt=0.0, le=5.0, description="linear acceleration")
    max_turn_accel_rad_s2: float = Field(3.0, gt=0.0, le=50.0, description="angular acceleration")
    deadman_s: float = Field(
        0.5, gt=0.0, le=5.0, description="motors stop when no velocity command came for this long"
    )
    control_hz: float = Field(20.0, ge=5.0, le=500.0, description="motor task update rate")


class DevicesConfig(Wiring):
    """``[devices]``: which backend drives the devices, and where the real ones live."""

    backend: Literal["sim", "real"] = Field(
        "sim", description="'sim' uses the simulated twins; 'real' the hardware drivers"
    )


class BusConfig(_Model):
    zenoh_config: Path = Field(
        Path("zenoh-local.json5"),
        description="Zenoh session config; a relative path is taken from the config's folder",
    )
    queue_depth: int = Field(
        64, ge=1, le=100_000, description="samples kept per subscriber before the oldest drops"
    )
    status_hz: float = Field(2.0, gt=0.0, le=50.0, description="daemon status publication rate")


class RobotConfig(_Model):
    """``configs/robot.toml``."""

    robot_id: str = Field(
        "duct1", pattern=r"^[a-z0-9_-]{1,32}$", description="first key segment after duct/"
    )
    body: BodySpec = Field(default_factory=BodySpec, description="chassis")
    drive: DriveSpec = Field(default_factory=DriveSpec, description="wheels and encoders")
    laser: LaserSpec = Field(default_factory=LaserSpec, description="scanner")
    arm: ArmSpec = Field(default_factory=ArmSpec, description="sweeping arm")
    rates: RatesSpec = Field(default_factory=RatesSpec, description="sensor rates")
    battery: BatterySpec = Field(default_factory=BatterySpec, description="battery")
    limits: LimitsConfig = Field(default_factory=LimitsConfig, description="motion limits")
    devices: DevicesConfig = Field(default_factory=DevicesConfig, description="device backends")
    bus: BusConfig = Field(default_factory=BusConfig, description="Zenoh bus")
    fusion: FusionConfig = Field(default_factory=FusionConfig, description="pose estimation")
    video: VideoConfig = Field(default_factory=VideoConfig, description="inspection video")

    @property
    def spec(self) -> RobotSpec:
        """The physical description the twins need."""
        return RobotSpec(
            body=self.body,
            drive=self.drive,
            laser=self.laser,
            arm=self.arm,
            rates=self.rates,
            battery=self.battery,
        )

    @model_validator(mode="after")
    def _reachable_limits(self) -> RobotConfig:
        wheel_speed = self.limits.max_speed_m_s + self.limits.max_turn_rate_rad_s * (
            self.drive.wheel_base_m / 2
        )
        if not math.isfinite(wheel_speed):
            raise ValueError("limits must be finite")
        return self


ModelT = TypeVar("ModelT", bound=BaseModel)


def _key_path(loc: tuple[int | str, ...]) -> str:
    path = ""
    for part in loc:
        path += f"[{part}]" if isinstance(part, int) else (f".{part}" if path else str(part))
    return path


def load_model(path: Path, model: type[ModelT]) -> ModelT:
    """Read a TOML file into ``model``; every problem becomes one :class:`ConfigError`."""
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(path, "", "file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(path, "", f"cannot read: {exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "", f"not valid TOML: {exc}") from None
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        reason = first["msg"]
        if first["type"] == "extra_forbidden":
            reason = "unknown key"
        more = len(exc.errors()) - 1
        if more:
            reason += f" (and {more} more problem{'s' if more > 1 else ''})"
        raise ConfigError(path, _key_path(tuple(first["loc"])), reason) from None


def resolve(base_file: Path, path: Path) -> Path:
    """A path from a config file, taken relative to that file's folder."""
    return path if path.is_absolute() else (base_file.parent / path)


def load_robot_config(path: Path) -> RobotConfig:
    config = load_model(path, RobotConfig)
    zenoh_file = resolve(path, config.bus.zenoh_config)
    if not zenoh_file.is_file():
        raise ConfigError(path, "bus.zenoh_config", f"{zenoh_file} does not exist")
    return config


def load_sim_config(path: Path) -> SimConfig:
    config = load_model(path, SimConfig)
    world = resolve(path, config.world)
    if not world.is_file():
        raise ConfigError(path, "world", f"{world} does not exist")
    return config
