"""What a trial drives and what may score it: the Devices bundle and the Truth protocol.

Devices are the four interfaces of robot/interfaces.py, whatever stands behind them: the twin, the physical
cell, or a recorded log. Truth is the ground truth that only the twin (or a recorded twin run) has; a trial
hands it to scoring only, never to perception.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Protocol, runtime_checkable

import numpy as np

from wiper_sim.robot.interfaces import Arm, Camera, Clock, Frame, Humidifier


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


@runtime_checkable
class Truth(Protocol):
    """The scoring ground truth of a twin run (sim.backend.GroundTruth, or record.RecordedTruth in a replay)."""

    def normal_stage(self) -> np.ndarray:
        """The plate's true unit normal in the stage frame."""

    def angles_deg(self) -> tuple[float, float]:
        """The plate's true (azimuth, elevation), degrees."""

    def mist_mask(self, frame: Frame) -> np.ndarray | None:
        """The true misted-area mask of `frame` (bool, the frame's shape), None where unknown."""

    def contact_wrench(self, tcp: str = "wiper") -> np.ndarray:
        """The true contact wrench at `tcp` (N, N·m; 6 values, world frame)."""

    def ink_alpha_pct(self) -> float | None:
        """The true wiped fraction α of the stain, %."""

    def reality(self) -> dict | None:
        """The reality profile's drawn errors of the trial (JSON-ready; result.json's `reality`), None where
        unknown (a log recorded before the profile existed)."""
