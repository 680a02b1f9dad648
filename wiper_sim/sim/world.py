"""The simulated cell in time: MuJoCo physics stepped in control ticks, with hooks for what lives on top of it.

Time on the twin passes only here. Devices (arm, humidifier, camera stream, mist, ink) register hooks that run
after every control tick, in order; the arm may also install a per-physics-step torque law (Cartesian
impedance). The world owns the seed's random generator, so a trial is reproducible end to end.
"""

from __future__ import annotations

from typing import Callable

import mujoco
import numpy as np

from wiper_sim.config import Scenario
from wiper_sim.geometry import invert
from wiper_sim.sim.scene import Cell, build_cell, stage_targets_rad

TickHook = Callable[["SimWorld", float], None]


class SimWorld:
    def __init__(self, scenario: Scenario, cell: Cell | None = None):
        self.scenario = scenario
        self.cell = cell or build_cell(scenario)
        self.model = self.cell.model
        self.data = mujoco.MjData(self.model)
        self.rng = np.random.default_rng(scenario.seed)
        self.control_dt = 1.0 / scenario.physics.control_rate_hz
        self.steps_per_tick = max(1, int(round(self.control_dt / self.model.opt.timestep)))
        self.control_dt = self.steps_per_tick * self.model.opt.timestep
        self._hooks: list[tuple[str, TickHook]] = []
        # Run after every physics step (dt = the MuJoCo timestep): sensing that must integrate finely.
        self._step_hooks: list[tuple[str, TickHook]] = []
        self.step_torque_law: Callable[[], None] | None = None
        self._plate_body = self.model.body("plate").id  # world_T_plate runs every control tick: no name lookup
        self._set_stage()

    # ------------------------------------------------------------------ stage
    def _set_stage(self) -> None:
        azimuth, elevation = stage_targets_rad(self.scenario)
        for joint, actuator, value in (("stage_azimuth", "stage_azimuth_act", azimuth),
                                       ("stage_elevation", "stage_elevation_act", elevation)):
            self.data.qpos[self.model.jnt_qposadr[self.model.joint(joint).id]] = value
            self.data.ctrl[self.model.actuator(actuator).id] = value
        mujoco.mj_forward(self.model, self.data)

    # ------------------------------------------------------------------ time
    @property
    def time(self) -> float:
        return float(self.data.time)

    def add_hook(self, name: str, hook: TickHook) -> None:
        self._hooks = [(n, h) for n, h in self._hooks if n != name]
        self._hooks.append((name, hook))

    def remove_hook(self, name: str) -> None:
        self._hooks = [(n, h) for n, h in self._hooks if n != name]

    def add_step_hook(self, name: str, hook: TickHook) -> None:
        self._step_hooks = [(n, h) for n, h in self._step_hooks if n != name]
        self._step_hooks.append((name, hook))

    def tick(self) -> None:
        """One control tick of physics (the torque law and the step hooks at every physics step), then every
        tick hook."""
        model, data, law, step_hooks = self.model, self.data, self.step_torque_law, self._step_hooks
        if law is None and not step_hooks:
            mujoco.mj_step(model, data, nstep=self.steps_per_tick)
        else:
            dt = model.opt.timestep
            step = mujoco.mj_step
            for _ in range(self.steps_per_tick):
                if law is not None:
                    law()
                step(model, data)
                for _, hook in step_hooks:
                    hook(self, dt)
        for _, hook in self._hooks:
            hook(self, self.control_dt)

    def run_for(self, duration_s: float) -> None:
        for _ in range(max(0, int(round(duration_s / self.control_dt)))):
            self.tick()

    # ------------------------------------------------------------------ ground truth (scoring and devices)
    def site_pose(self, name: str) -> np.ndarray:
        site = self.model.site(name).id
        pose = np.eye(4)
        pose[:3, :3] = self.data.site_xmat[site].reshape(3, 3)
        pose[:3, 3] = self.data.site_xpos[site]
        return pose

    def world_T_plate(self) -> np.ndarray:
        body = self._plate_body
        pose = np.eye(4)
        pose[:3, :3] = self.data.xmat[body].reshape(3, 3)
        pose[:3, 3] = self.data.xpos[body]
        return pose

    def plate_T(self, world_T_x: np.ndarray) -> np.ndarray:
        return invert(self.world_T_plate()) @ world_T_x

    def true_normal_stage(self) -> np.ndarray:
        """The plate's outward normal in the stage frame (ground truth: for scoring only)."""
        world_n = self.world_T_plate()[:3, 2]
        return self.cell.world_T_stage[:3, :3].T @ world_n
