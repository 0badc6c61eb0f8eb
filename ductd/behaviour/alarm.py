"""What the buzzer and the LEDs do in each alarm, so a person can tell them apart.

A pattern is a repeating timeline of ``(on_s, off_s)`` pulses for the LEDs and a buzzer
beep of ``beep_s`` every ``beep_every_s`` seconds. The number of LED flashes per cycle
says which alarm it is: 1 stuck, 2 faulted, 3 finished away from home, 4 fell.
"""

from __future__ import annotations

from dataclasses import dataclass

from .fsm import AlarmKind


@dataclass(frozen=True)
class AlarmPattern:
    flashes: int  # LED flashes per cycle
    flash_s: float = 0.2  # each flash on, then off for the same time
    cycle_s: float = 3.0  # one cycle: the flashes, then dark
    beep_s: float = 0.3
    beep_every_s: float = 10.0

    def led_on(self, t_s: float) -> bool:
        """Whether the LEDs are lit ``t_s`` seconds after the alarm started."""
        phase = t_s % self.cycle_s
        pulse, within = divmod(phase, 2.0 * self.flash_s)
        return pulse < self.flashes and within < self.flash_s

    def buzzer_on(self, t_s: float) -> bool:
        return t_s % self.beep_every_s < self.beep_s


PATTERNS = {
    AlarmKind.STUCK: AlarmPattern(flashes=1),
    AlarmKind.FAULTED: AlarmPattern(flashes=2),
    AlarmKind.AWAY: AlarmPattern(flashes=3),
    AlarmKind.FELL: AlarmPattern(flashes=4),
}
