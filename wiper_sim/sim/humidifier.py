"""The ultrasonic humidifier in the twin, behind the Humidifier interface.

While on, every control tick it hands the nozzle's pose in the plate frame to the mist field, which deposits
water where the plume lands. A ray from the nozzle along its axis decides whether something other than the
plate (or its decals) is in the way: then nothing reaches the plate.
"""

from __future__ import annotations

import mujoco
import numpy as np

from wiper_sim.sim.world import SimWorld


class SimHumidifier:
    def __init__(self, world: SimWorld, mist_layer):
        self.world = world
        self.mist_layer = mist_layer
        self._intensity = 0.0
        self.nozzle_site = world.model.site("nozzle").id
        cell = world.cell
        self._plate_geoms = {cell.ids["geom:plate_face"], cell.ids["geom:mist_decal"], cell.ids["geom:ink_decal"]}
        self._tool_body = world.model.body("ezgripper").id
        self.on_time_s = 0.0
        world.add_hook("humidifier", self._tick)

    @property
    def is_on(self) -> bool:
        return self._intensity > 0.0

    def on(self, intensity: float = 1.0) -> None:
        if not 0.0 < intensity <= 1.0:
            raise ValueError(f"humidifier intensity = {intensity!r}: allowed: (0, 1]")
        self._intensity = float(intensity)

    def off(self) -> None:
        self._intensity = 0.0

    def _occluded(self, world_T_nozzle: np.ndarray) -> bool:
        """Is the first thing on the nozzle's axis something other than the plate?"""
        geom_id = np.array([-1], dtype=np.int32)
        origin = world_T_nozzle[:3, 3].copy()
        direction = world_T_nozzle[:3, 2].copy()
        distance = mujoco.mj_ray(self.world.model, self.world.data, origin, direction, None, 1,
                                 self._tool_body, geom_id)
        return distance >= 0 and int(geom_id[0]) not in self._plate_geoms

    def _tick(self, world: SimWorld, dt: float) -> None:
        if not self.is_on:
            return
        self.on_time_s += dt
        world_T_nozzle = world.site_pose("nozzle")
        self.mist_layer.deposit(world.plate_T(world_T_nozzle), dt, self._intensity,
                                occluded=self._occluded(world_T_nozzle))
