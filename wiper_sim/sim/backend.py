"""The twin's devices, assembled: a SimWorld with its arm, humidifier, gripper camera, mist and ink.

`SimBackend(scenario)` is what a trial gets on the twin: `.arm`, `.humidifier`, `.camera`, `.clock` behind the
interfaces of robot/interfaces.py, and `.truth` — the simulator's ground truth, for scoring only (a hardware
backend has no `.truth`; perception never receives it). `.reality` holds the reality profile's drawn errors
(sim/reality.py): the devices apply them, the truth reports them.
"""

from __future__ import annotations

import numpy as np

from wiper_sim.config import Scenario
from wiper_sim.geometry import CameraIntrinsics
from wiper_sim.robot.interfaces import Frame
from wiper_sim.sim.arm import SimArm
from wiper_sim.sim.camera import SimCamera, SimRenderer, decal_board
from wiper_sim.sim.humidifier import SimHumidifier
from wiper_sim.sim.mist_decal import MistDecal
from wiper_sim.sim.mist_light import ViewShading
from wiper_sim.sim.mist_truth import TrueMask
from wiper_sim.sim.reality import reality_of
from wiper_sim.sim.world import SimWorld


class SimClock:
    """Simulated time; waiting steps the physics with every device holding its last command."""

    def __init__(self, world: SimWorld):
        self.world = world

    def now(self) -> float:
        return self.world.time

    def wait(self, duration_s: float) -> None:
        self.world.run_for(duration_s)


class GroundTruth:
    """What only the simulator knows. Scoring and tests read it; a trial's perception never does."""

    def __init__(self, backend: "SimBackend"):
        self._backend = backend

    def normal_stage(self) -> np.ndarray:
        return self._backend.world.true_normal_stage()

    def angles_deg(self) -> tuple[float, float]:
        plate = self._backend.world.scenario.plate
        return plate.azimuth_deg, plate.elevation_deg

    def mist_mask(self, frame: Frame) -> np.ndarray | None:
        return self._backend.camera.truth_masks.get(frame.meta.get("index"))

    def mist_visible_area_mm2(self) -> float:
        return float(self._backend.mist.visible_area_mm2())

    def ink_alpha_pct(self) -> float | None:
        ink = self._backend.ink
        return None if ink is None else float(ink.true_alpha_pct())

    def contact_wrench(self, tcp: str = "wiper") -> np.ndarray:
        return self._backend.arm.true_contact_wrench(tcp)

    def contact_force_steps(self) -> np.ndarray:
        """(N, 2): (time s, true pad-plate normal force N) at every physics step since the last call."""
        return self._backend.arm.drain_true_pad_forces()

    def reality(self) -> dict:
        """The reality profile's drawn errors of this trial (sim/reality.py), JSON-ready."""
        return self._backend.reality.record()


class MistLayer:
    """Glue between the mist field and the world: evaporation every tick, the decal's texture and the true mask."""

    def __init__(self, world: SimWorld, mist):
        self.world = world
        self.mist = mist
        self.decal = MistDecal(mist)
        self.truth_mask = TrueMask(mist)
        self.board = decal_board(world)
        if self.decal.view_dependent:  # forward scattering: shaded per frame for the camera being rendered
            self.shading = ViewShading(world, mist)
            # Only the wet window is shaded: a dry film's texture (all transparent) is the same from every view.
            self.board.register("mist_decal", lambda camera_world_m: self.decal.rgba(
                double_draw_correction=True, shade=self.shading.factor(camera_world_m)), view_dependent=True,
                view_matters=lambda: self.mist.wet_window is not None)
        else:
            self.board.register("mist_decal", lambda: self.decal.rgba(double_draw_correction=True))
        self._wet = False
        self._ticks = 0
        world.add_hook("mist", self._tick)

    def deposit(self, plate_T_nozzle: np.ndarray, dt: float, intensity: float, occluded: bool) -> None:
        if self.mist.deposit(plate_T_nozzle, dt, intensity, occluded=occluded) > 0.0:
            self._wet = True

    def _tick(self, world: SimWorld, dt: float) -> None:
        room = world.scenario.room
        self.mist.evaporate(dt, room.temperature_c, room.humidity_pct)
        if self._wet:
            self.board.touch("mist_decal")
            self._ticks += 1
            # A dry plate needs no more texture uploads; checking the water now and then is cheap enough.
            if self._ticks % 50 == 0 and self.mist.water_volume_ul() <= 0.0:
                self._wet = False

    def has_visible_mist(self) -> bool:
        return self._wet and self.mist.visible_area_mm2() > 0.0

    def true_mask(self, plate_T_cam: np.ndarray, intrinsics: CameraIntrinsics, occluded: np.ndarray) -> np.ndarray:
        return self.truth_mask.project(plate_T_cam, intrinsics, occluded)


class SimBackend:
    def __init__(self, scenario: Scenario, with_ink: bool = True):
        from wiper_sim.sim.mist import MistField

        self.scenario = scenario
        self.world = SimWorld(scenario)
        self.mist = MistField.from_scenario(scenario, np.random.default_rng(self.world.rng.integers(2**63)))
        self.mist_layer = MistLayer(self.world, self.mist)
        self.ink = None
        if with_ink:
            from wiper_sim.sim.ink_layer import InkLayer

            self.ink_layer = InkLayer(self.world, np.random.default_rng(self.world.rng.integers(2**63)))
            self.ink = self.ink_layer.ink
        # The reality profile's errors, from their own random streams (the world's generator is not touched).
        self.reality = reality_of(self.world)
        self.arm = SimArm(self.world)
        self.humidifier = SimHumidifier(self.world, self.mist_layer)
        self.camera = SimCamera(self.world, truth_mask_fn=self.mist_layer.true_mask,
                                truth_needed=self.mist_layer.has_visible_mist)
        self.clock = SimClock(self.world)
        self.truth = GroundTruth(self)
        self._overview: SimRenderer | None = None

    def render_overview(self, width: int = 1280, height: int = 720) -> np.ndarray:
        """The overview camera's view (for videos and pictures; no noise or blur)."""
        if self._overview is None or self._overview.renderer.width != width:
            self._overview = SimRenderer(self.world, width, height)
        return self._overview.render("overview_camera")

    def close(self) -> None:
        self.humidifier.off()
        self.camera.close()
        if self._overview is not None:
            self._overview.close()
