"""The devices a trial drives, whatever stands behind them: the twin, the physical cell, or a recorded log."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

from wiper_sim.robot.interfaces import Arm, Camera, Clock, Humidifier


@dataclass
class Devices:
    arm: Arm
    humidifier: Humidifier
    camera: Camera
    clock: Clock
    # Called with (phase, fraction done 0..1) as a trial advances; the CLI draws a progress bar from it.
    progress: Callable[[str, float], None] = field(default=lambda phase, fraction: None)

    def report(self, phase: str, fraction: float) -> None:
        self.progress(phase, fraction)
