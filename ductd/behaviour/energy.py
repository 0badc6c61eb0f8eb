"""Is there still enough battery to drive home? (rather than a fixed voltage threshold)

The energy to get home is the time it takes along the planned path home, at the cruise
speed, times the power drawn while driving (the idle draw of the electronics plus the
motors' draw, proportional to speed in the battery model of ``[battery]``), plus a
margin. The energy left is the capacity times the state of charge the battery reports
(or that its voltage gives, linear between empty and full).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class EnergyModel:
    capacity_wh: float
    idle_w: float
    motor_w_per_m_s: float
    full_v: float
    empty_v: float

    def drive_power_w(self, speed_m_s: float) -> float:
        return self.idle_w + self.motor_w_per_m_s * speed_m_s

    def energy_home_j(self, path_m: float, speed_m_s: float) -> float:
        """Joules to drive ``path_m`` at ``speed_m_s`` (the electronics included)."""
        if speed_m_s <= 0.0:
            raise ValueError("speed_m_s must be positive")
        return path_m / speed_m_s * self.drive_power_w(speed_m_s)

    def energy_left_j(self, voltage_v: float) -> float:
        span = self.full_v - self.empty_v
        soc = min(1.0, max(0.0, (voltage_v - self.empty_v) / span))
        return soc * self.capacity_wh * 3600.0


def should_return(
    model: EnergyModel,
    voltage_v: float,
    path_home_m: float,
    speed_m_s: float,
    *,
    margin: float = 1.5,
    reserve_j: float = 600.0,
) -> str:
    """Why the robot must head home now ("" if it may carry on).

    ``margin`` scales the estimate (detours, slip, replanning); ``reserve_j`` is kept for
    waiting to be found if the return still fails (the alarm runs on it).
    """
    need_j = margin * model.energy_home_j(path_home_m, speed_m_s) + reserve_j
    left_j = model.energy_left_j(voltage_v)
    if left_j <= need_j:
        return (
            f"{left_j / 3600:.2f} Wh left, {need_j / 3600:.2f} Wh needed for "
            f"{path_home_m:.1f} m home (x{margin:g} + reserve)"
        )
    return ""
