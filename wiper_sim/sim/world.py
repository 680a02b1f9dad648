"""The simulated cell in time: MuJoCo physics stepped in control ticks, with hooks for what lives on top of it.

Time on the twin passes only here. Devices (arm, humidifier, camera stream, mist, ink) register hooks that run
after every control tick, in order; the arm may also install a per-physics-step torque law (Cartesian
impedance). The world owns the seed's random generator, so a trial is reproducible end to end.

A device whose per-step work is compiled can also install a native step runner (sim/native_steps.py): it runs a
tick's steps from compiled code, with its own per-step work, as long as no step leaves a contact; the other step
hooks then take those contact-free steps in one batch call. The results are the per-step path's, bit for bit.
"""

from __future__ import annotations

from typing import Callable

import mujoco
import numpy as np

from wiper_sim.config import Scenario
from wiper_sim.geometry import identity4, invert
from wiper_sim.sim.scene import Cell, build_cell, stage_targets_rad

TickHook = Callable[["SimWorld", float], None]
# A step hook's batch form for a run of contact-free physics steps (mjData.ncon == 0 after each): their sim times s.
ContactFreeSteps = Callable[["SimWorld", np.ndarray], None]
# Runs up to n physics steps natively with its owner's per-step work, writing their times into the (n,) array, and
# stops after a step that leaves a contact, whose per-step work it leaves undone; returns the steps run (0: none, the
# per-step path runs them).
NativeSteps = Callable[[int, np.ndarray], int]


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
        self._contact_free: dict[str, ContactFreeSteps] = {}
        self._native: tuple[str, NativeSteps] | None = None  # (the step hook it does the work of, the runner)
        self._step_times = np.zeros(self.steps_per_tick)
        self._ticked = False  # the first tick runs through the bindings (sim/native_steps.py says why)
        self._batchable: tuple = (None, False)  # (the step-hook list checked, whether each hook has a batch)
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

    def add_step_hook(self, name: str, hook: TickHook, *, contact_free: ContactFreeSteps | None = None,
                      native: NativeSteps | None = None) -> None:
        """`hook(world, dt)` after every physics step. `contact_free(world, times)`, if given, does what the hook
        does for a run of steps without contacts, in one call. `native`, if given, runs steps natively with this
        hook's own work for each (then `contact_free` is called for the same steps with what the runner leaves)."""
        self._step_hooks = [(n, h) for n, h in self._step_hooks if n != name]
        self._step_hooks.append((name, hook))
        self._contact_free.pop(name, None)
        if contact_free is not None:
            self._contact_free[name] = contact_free
        if native is not None:
            self._native = (name, native)
        elif self._native is not None and self._native[0] == name:
            self._native = None

    def tick(self) -> None:
        """One control tick of physics (the torque law and the step hooks at every physics step), then every
        tick hook."""
        model, data, law, step_hooks = self.model, self.data, self.step_torque_law, self._step_hooks
        if law is None and not step_hooks:
            mujoco.mj_step(model, data, nstep=self.steps_per_tick)
        else:
            dt = model.opt.timestep
            done = self._native_steps() if law is None else 0
            step = mujoco.mj_step
            for _ in range(done, self.steps_per_tick):
                if law is not None:
                    law()
                step(model, data)
                for _, hook in step_hooks:
                    hook(self, dt)
        self._ticked = True
        for _, hook in self._hooks:
            hook(self, self.control_dt)

    def _native_steps(self) -> int:
        """The tick's steps run natively while none leaves a contact; returns how many ran (their step hooks done:
        the runner's own, the others' batches, and every hook for a last step that left a contact)."""
        native, step_hooks = self._native, self._step_hooks
        if native is None or not self._ticked:
            return 0
        if self._batchable[0] is not step_hooks:  # checked once a list: the runner's own hook is one of them, and
            names = [name for name, _ in step_hooks]  # every hook has a contact-free batch
            self._batchable = (step_hooks, native[0] in names and all(n in self._contact_free for n in names))
        if not self._batchable[1]:
            return 0
        times = self._step_times
        done = native[1](self.steps_per_tick, times)
        if done == 0:
            return 0
        touched = self.data.ncon > 0  # the last step left a contact: its per-step work is the hooks' own
        free = done - 1 if touched else done
        if free:
            for name, _ in step_hooks:
                self._contact_free[name](self, times[:free])
        if touched:
            dt = self.model.opt.timestep
            for _, hook in step_hooks:
                hook(self, dt)
        return done

    def run_for(self, duration_s: float) -> None:
        for _ in range(max(0, int(round(duration_s / self.control_dt)))):
            self.tick()

    # ------------------------------------------------------------------ ground truth (scoring and devices)
    def site_pose(self, name: str) -> np.ndarray:
        site = self.model.site(name).id
        pose = identity4()
        pose[:3, :3] = self.data.site_xmat[site].reshape(3, 3)
        pose[:3, 3] = self.data.site_xpos[site]
        return pose

    def world_T_plate(self) -> np.ndarray:
        body = self._plate_body
        pose = identity4()
        pose[:3, :3] = self.data.xmat[body].reshape(3, 3)
        pose[:3, 3] = self.data.xpos[body]
        return pose

    def plate_T(self, world_T_x: np.ndarray) -> np.ndarray:
        return invert(self.world_T_plate()) @ world_T_x

    def true_normal_stage(self) -> np.ndarray:
        """The plate's outward normal in the stage frame (ground truth: for scoring only)."""
        world_n = self.world_T_plate()[:3, 2]
        return self.cell.world_T_stage[:3, :3].T @ world_n
