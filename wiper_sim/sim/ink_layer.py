"""Glue between the ink field and the world: removal from MuJoCo's contacts, and the ink decal's texture.

Every control tick the contacts between the wiping pad and the plate are read from MuJoCo: their points in the
plate frame, normal forces, and the pad's sliding velocity there. The ink field applies its Preston-like
removal under the pad's footprint around each point.
"""

from __future__ import annotations

import mujoco
import numpy as np

from wiper_sim.sim.camera import decal_board
from wiper_sim.sim.world import SimWorld


class InkLayer:
    def __init__(self, world: SimWorld, rng: np.random.Generator):
        from wiper_sim.sim.ink import InkField

        scenario = world.scenario
        self.world = world
        self.ink = InkField(scenario.plate.size_mm, scenario.mist.grid_mm, scenario.ink, rng)
        model = world.model
        cell = world.cell
        self.pad_geom = cell.ids["geom:wiper_pad"]
        self.plate_geom = cell.ids["geom:plate_face"]
        pad_size = model.geom_size[self.pad_geom]
        # Contact points of a box pad lie at its corners; each stands for a quarter of the face.
        self.patch_half_mm = np.array([pad_size[0], pad_size[1]]) * 1000.0 / 2.0
        self.board = decal_board(world)
        self.board.register("ink_decal", self.ink.rgba_texture)
        self.contact_force_n = 0.0
        self.in_contact = False
        self._buf = np.zeros(6)
        world.add_hook("ink", self._tick)

    def pad_contacts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(points in the plate frame mm (K, 2), normal forces N (K,), sliding velocities mm/s (K, 2))."""
        model, data = self.world.model, self.world.data
        world_T_plate = self.world.world_T_plate()
        r_plate = world_T_plate[:3, :3]
        points, forces, velocities = [], [], []
        pad_body = model.geom_bodyid[self.pad_geom]
        vel = np.zeros(6)
        for i in range(data.ncon):
            contact = data.contact[i]
            pair = {contact.geom1, contact.geom2}
            if pair != {self.pad_geom, self.plate_geom}:
                continue
            mujoco.mj_contactForce(model, data, i, self._buf)
            local = r_plate.T @ (contact.pos - world_T_plate[:3, 3])
            # The pad point's velocity (world), minus the plate's (the stage holds still but may sway).
            mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, pad_body, vel, 0)
            body_pos = data.xpos[pad_body]
            v_point = vel[3:] + np.cross(vel[:3], contact.pos - body_pos)
            v_plate = r_plate.T @ v_point
            points.append(local[:2] * 1000.0)
            forces.append(max(self._buf[0], 0.0))
            velocities.append(v_plate[:2] * 1000.0)
        if not points:
            return np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2))
        return np.array(points), np.array(forces), np.array(velocities)

    def _tick(self, world: SimWorld, dt: float) -> None:
        points, forces, velocities = self.pad_contacts()
        self.contact_force_n = float(forces.sum())
        self.in_contact = len(forces) > 0 and self.contact_force_n > 0.0
        if self.in_contact:
            self.ink.wipe(points, forces, velocities, self.patch_half_mm, dt)
            self.board.touch("ink_decal")
