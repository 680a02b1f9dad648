"""Glue between the ink field and the world: removal under the pad from MuJoCo's contacts, and the ink decal.

Every control tick the contacts between the wiping pad (`wiper_pad`) and the plate (`plate_face`) are read from
MuJoCo; their normal forces add up to the pad's total contact force F (N). The pad in the MJCF is a rigid box on a
sprung slide (2000 N/m): a tilted box touches the glass at a corner or an edge, while the real sponge (25 mm of
foam) conforms and presses over much of its face. So the force is spread over the pad's face as a Winkler foam:
the face is a grid of cells (PATCH_CELL_MM), each at its own gap g_i (mm) from the plate plane, taken from the
pad's pose in MuJoCo; the foam's areal stiffness k_w (N/mm per mm²) is the slide spring's stiffness over the face
area, so that a flat pad compresses as the slide does; cell i carries k_w A_i (c - g_i)+ with the compression c
chosen so that the cells' forces sum to F. A flat pad presses uniformly; a pad tilted by 5.8° presses harder on
its low side and may lift off its high side. Each cell's sliding velocity is the pad's rigid-body velocity at the
cell, in the plate frame. The ink field applies its Preston-like removal under each cell (sim/ink.py).
"""

from __future__ import annotations

import mujoco
import numpy as np

from wiper_sim.sim.camera import decal_board
from wiper_sim.sim.world import SimWorld

PATCH_CELL_MM = 5.0
"""Edge of a footprint cell of the pad's face (mm): 8 x 12 cells for the 40 x 60 mm pad."""


def winkler_forces(gaps_mm: np.ndarray, total_n: float, stiffness_n_per_mm: np.ndarray) -> np.ndarray:
    """Forces (N) of a bed of springs pressed so that they sum to `total_n`.

    Args:
        gaps_mm: (N,) gap of each spring's free end to the surface (mm, < 0 where the rigid face is behind it).
        total_n: the total normal force (N, >= 0).
        stiffness_n_per_mm: (N,) stiffness of each spring (N/mm, > 0), k_w times the cell's area.

    Returns:
        (N,) forces k_i (c - g_i)+ with c such that they sum to total_n (all zero when total_n is 0).
    """
    gaps = np.asarray(gaps_mm, dtype=float)
    k = np.broadcast_to(np.asarray(stiffness_n_per_mm, dtype=float), gaps.shape)
    if total_n <= 0.0 or gaps.size == 0:
        return np.zeros_like(gaps)
    order = np.argsort(gaps)
    g, ks = gaps[order], k[order]
    k_cum, kg_cum = np.cumsum(ks), np.cumsum(ks * g)
    # With the m lowest cells in contact: F = c K_m - KG_m, valid while c <= the next gap.
    c_all = (total_n + kg_cum) / k_cum
    nxt = np.append(g[1:], np.inf)
    m = int(np.argmax(c_all <= nxt))
    c = c_all[m]
    return np.maximum(c - gaps, 0.0) * k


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
        half = model.geom_size[self.pad_geom] * 1000.0  # (x, y, z) half-sizes, mm
        nx, ny = (max(1, int(round(2 * h / PATCH_CELL_MM))) for h in half[:2])
        self.patch_half_mm = np.array([half[0] / nx, half[1] / ny])
        xs = (np.arange(nx) + 0.5) * 2 * self.patch_half_mm[0] - half[0]
        ys = (np.arange(ny) + 0.5) * 2 * self.patch_half_mm[1] - half[1]
        gx, gy = np.meshgrid(xs, ys)
        # Face cell centres in the pad geom's frame (m); the face is the geom's +z side.
        self.face_points_geom = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, half[2])]) / 1000.0
        slide = model.joint("wiper_pad_slide").id
        face_area_mm2 = 4.0 * half[0] * half[1]
        foam_n_per_mm3 = model.jnt_stiffness[slide] / 1000.0 / face_area_mm2
        self.cell_stiffness_n_per_mm = foam_n_per_mm3 * 4.0 * self.patch_half_mm[0] * self.patch_half_mm[1]
        self.board = decal_board(world)
        self.board.register("ink_decal", self.ink.rgba_texture)
        self.contact_force_n = 0.0
        self.in_contact = False
        self._buf = np.zeros(6)
        self._vel = np.zeros(6)
        world.add_hook("ink", self._tick)

    def contact_force(self) -> float:
        """Total normal force (N) of MuJoCo's pad-plate contacts now."""
        model, data = self.world.model, self.world.data
        total = 0.0
        for i in range(data.ncon):
            contact = data.contact[i]
            if {contact.geom1, contact.geom2} != {self.pad_geom, self.plate_geom}:
                continue
            mujoco.mj_contactForce(model, data, i, self._buf)
            total += max(self._buf[0], 0.0)
        return total

    def pad_contacts(self, total_n: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The pad's pressing face cells: (points in the plate frame mm (K, 2), normal forces N (K,), sliding
        velocities relative to the plate mm/s (K, 2)); cells that carry no force are left out."""
        model, data = self.world.model, self.world.data
        total = self.contact_force() if total_n is None else total_n
        if total <= 0.0:
            return np.zeros((0, 2)), np.zeros(0), np.zeros((0, 2))
        world_T_plate = self.world.world_T_plate()
        r_plate, o_plate = world_T_plate[:3, :3], world_T_plate[:3, 3]
        r_geom = data.geom_xmat[self.pad_geom].reshape(3, 3)
        points_world = data.geom_xpos[self.pad_geom] + self.face_points_geom @ r_geom.T
        local_mm = (points_world - o_plate) @ r_plate * 1000.0
        forces = winkler_forces(local_mm[:, 2], total, self.cell_stiffness_n_per_mm)
        on = forces > 0.0
        pad_body = model.geom_bodyid[self.pad_geom]
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, pad_body, self._vel, 0)
        v_world = self._vel[3:] + np.cross(self._vel[:3], points_world[on] - data.xpos[pad_body])
        # The plate holds still on its stage; its own sway is negligible against the pad's 50 mm/s.
        v_plate = v_world @ r_plate * 1000.0
        return local_mm[on, :2], forces[on], v_plate[:, :2]

    def _tick(self, world: SimWorld, dt: float) -> None:
        self.contact_force_n = self.contact_force()
        self.in_contact = self.contact_force_n > 0.0
        if self.in_contact:
            points, forces, velocities = self.pad_contacts(self.contact_force_n)
            self.ink.wipe(points, forces, velocities, self.patch_half_mm, dt)
            self.board.touch("ink_decal")
