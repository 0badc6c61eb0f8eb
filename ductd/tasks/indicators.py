"""LEDs and buzzer: lights on while the daemon runs, a short beep at start, and the alarm.

When the mission sets an alarm (``DaemonState.alarm``: stuck, faulted, finished away
from home, fell), the LEDs flash the alarm's pattern and the buzzer beeps periodically
(``ductd/behaviour/alarm.py``), until someone comes and stops the daemon.
"""

from __future__ import annotations

from drivers.base import Clock
from drivers.buzzer import Buzzer
from drivers.leds import Leds

from ..behaviour.alarm import PATTERNS
from ..behaviour.fsm import AlarmKind
from .state import DaemonState

#: How often the alarm pattern is updated.
ALARM_TICK_S = 0.1
#: How often the task looks for an alarm while there is none.
WATCH_S = 0.5


async def run_indicators(
    leds: Leds, buzzer: Buzzer, clock: Clock, state: DaemonState | None = None
) -> None:
    """Lights on for the camera; one 0.2 s beep says the daemon is up; then the alarm."""
    try:
        await leds.set_level(1.0)
        await buzzer.set_on(True)
        await clock.sleep(0.2)
        await buzzer.set_on(False)
        while state is None or state.alarm is None:
            await clock.sleep(WATCH_S if state is not None else 3600.0)
        pattern = PATTERNS[AlarmKind(state.alarm)]
        start_s = clock.now()
        lit = beeping = None
        while True:
            t_s = clock.now() - start_s
            if (on := pattern.led_on(t_s)) != lit:
                await leds.set_level(1.0 if on else 0.0)
                lit = on
            if (beep := pattern.buzzer_on(t_s)) != beeping:
                await buzzer.set_on(beep)
                beeping = beep
            await clock.sleep(ALARM_TICK_S)
    finally:
        await buzzer.set_on(False)
        await leds.set_level(0.0)
