"""Glue between the ink field and the world: removal under the pad at every physics step, and the ink decal.

The pad (assets/ezgripper/ezgripper.xml) is a sponge whose face is a 3 x 4 bed of sprung sphere tufts, each on
its own slide (185 N/m) behind a 20 kN/m backing: 2.0 N/mm for the whole pad pressed flat (5 N squeeze it
2.5 mm), a 40 (x) x 60 (y) mm footprint of 12 tiles of 13.3 x 15 mm. Every tuft that touches the plate is one
MuJoCo contact, so the contact patch is the set of touching tufts, as MuJoCo reports it at each step.

At every physics step (a world step hook, independent of the control rate) the pad-plate contacts are read
(sim/arm.py `pad_plate_contacts`: position, normal force). Tuft k's tile, axis-aligned in the plate frame and
centred on its contact point, carries its normal force F_k over the tile's area A_k, p_k = F_k / A_k; it slides
by s_k (mm), the plate-plane displacement of its contact point since the previous step. Preston's law gives the
step's removal depth k_P (p_k - p_pickup)+ s_k (µm; ink constants in InkConfig, sim/ink.py).

Painting the 1 mm ink grid every 2 ms step would cost more than the physics, so each step only stores its
contacts; at the end of a control tick every step's tiles, each with its own depth, go to the ink field in one
call (InkField.remove_tiles). Budgets add exactly (removing b1 then b2 lifts what b1 + b2 does), so the removal
is the per-step integral whatever the control rate; only the smear laid behind a tile lands at the end of the
tick rather than step by step (within 2 to 20 ms).
"""

from __future__ import annotations

import numpy as np

from wiper_sim.geometry import identity4
from wiper_sim.sim import ink_kernels
from wiper_sim.sim.arm import PadContacts
from wiper_sim.sim.camera import decal_board
from wiper_sim.sim.world import SimWorld


_NO_TUFTS = (np.zeros(0, dtype=int), np.zeros((0, 2)), np.zeros(0))
for _array in _NO_TUFTS:
    _array.flags.writeable = False  # shared: no tuft touches this step


def tuft_grid(positions_pad_mm: np.ndarray) -> tuple[int, int]:
    """Columns (along pad x) and rows (along pad y) of a grid of tuft centres (N, 2) in the pad frame (mm)."""
    pts = np.asarray(positions_pad_mm, dtype=float).reshape(-1, 2)
    nx = len(np.unique(np.round(pts[:, 0], 3)))
    ny = len(np.unique(np.round(pts[:, 1], 3)))
    if nx * ny != len(pts):
        raise ValueError(f"the pad's {len(pts)} tufts do not form a grid ({nx} x {ny} distinct x, y)")
    return nx, ny


class InkLayer:
    def __init__(self, world: SimWorld, rng: np.random.Generator):
        from wiper_sim.sim.ink import InkField

        import mujoco

        scenario = world.scenario
        self.world = world
        self.ink = InkField(scenario.plate.size_mm, scenario.mist.grid_mm, scenario.ink, rng)
        model, data = world.model, world.data
        cell = world.cell
        self.pad_geom = cell.ids["geom:wiper_pad"]  # the sponge's box: its frame and face size
        self.plate_geom = cell.ids["geom:plate_face"]
        self.contacts = PadContacts.of(world)
        self.tuft_geoms = self.contacts.pad_geoms
        n = len(self.tuft_geoms)
        if n == 0:
            raise ValueError("the pad has no contact geoms under wiper_pad_body")
        self._tuft_of = np.full(model.ngeom, -1, dtype=int)
        self._tuft_of[self.tuft_geoms] = np.arange(n)
        mujoco.mj_kinematics(model, data)
        r_pad = data.geom_xmat[self.pad_geom].reshape(3, 3)
        tufts_pad_mm = (data.geom_xpos[self.tuft_geoms] - data.geom_xpos[self.pad_geom]) @ r_pad * 1000.0
        nx, ny = tuft_grid(tufts_pad_mm[:, :2])
        face_half_mm = model.geom_size[self.pad_geom][:2] * 1000.0
        self.footprint_mm = 2.0 * face_half_mm
        self.tile_half_pad_mm = face_half_mm / np.array([nx, ny])
        self._plate_body = model.body("plate").id
        # The tile's size in the plate frame, as the pad stood at the end of the last tick (it turns slowly): its
        # frames kept every tick, the size worked out from them only for a tick that removes.
        self._tile_at = self._tile_frames()
        self.board = decal_board(world)
        self.board.register("ink_decal", self.ink.rgba_texture)
        self.step_force_n = 0.0
        self.contact_force_n = 0.0
        self.in_contact = False
        self.lifted_steps = 0
        # The steps of the current tick: each tuft's contact point (plate mm, NaN out of contact) and force (N).
        self._prev_xy = np.full((n, 2), np.nan)  # the last step of the previous tick
        self._steps = 0
        self._touched_steps = 0  # of the stored steps, those with a tuft on the plate (none: nothing to remove)
        self._xy = np.full((world.steps_per_tick, n, 2), np.nan)
        self._force = np.zeros((world.steps_per_tick, n))
        world.add_step_hook("ink", self._step, contact_free=self._contact_free_steps)
        world.add_hook("ink", self._tick)

    # ------------------------------------------------------------------ per physics step
    def _tile_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """What the tile's size is turned by, now: the plate's and the pad's rotations, (9,) copies of MuJoCo's."""
        data = self.world.data
        return data.xmat[self._plate_body].copy(), data.geom_xmat[self.pad_geom].copy()

    def _tile_half_from(self, plate_xmat: np.ndarray, pad_xmat: np.ndarray) -> np.ndarray:
        """Half-sizes (mm) along plate x and y of a tuft's tile, its pad-frame tile turned into the plate frame by
        the rotations `_tile_frames` kept."""
        world_T_plate = identity4()  # laid out as SimWorld.world_T_plate lays it out (the product's BLAS call alike)
        world_T_plate[:3, :3] = plate_xmat.reshape(3, 3)
        plate_R_pad = np.abs((world_T_plate[:3, :3].T @ pad_xmat.reshape(3, 3))[:2, :2])
        return plate_R_pad @ self.tile_half_pad_mm

    def pad_contacts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The touching tufts now: (tuft index (K,), contact points in the plate frame mm (K, 2), normal forces
        N (K,)); several contacts of one tuft are merged (forces summed, point force-weighted)."""
        data = self.world.data
        geoms, pos_world, force = self.contacts.read()
        if geoms.size == 0:
            return _NO_TUFTS
        r_plate = data.xmat[self._plate_body].reshape(3, 3)
        xy = ((pos_world - data.xpos[self._plate_body]) @ r_plate[:, :2]) * 1000.0
        idx = self._tuft_of[geoms]
        if len(set(idx.tolist())) != idx.size:  # a tuft with several contacts (a set: np.unique sorts, slower)
            uniq, inv = np.unique(idx, return_inverse=True)
            f = np.bincount(inv, weights=force)
            w = np.where(f[inv] > 0, force / np.where(f[inv] > 0, f[inv], 1.0), 1.0 / np.bincount(inv)[inv])
            xy = np.column_stack([np.bincount(inv, weights=w * xy[:, 0]), np.bincount(inv, weights=w * xy[:, 1])])
            idx, force = uniq, f
        return idx, xy, force

    def _step(self, world: SimWorld, dt: float) -> None:
        self._store_step(*self.pad_contacts())

    def _contact_free_steps(self, world: SimWorld, times: np.ndarray) -> None:
        """_step for steps without contacts (mjData.ncon == 0): no tuft touches in any of them."""
        for _ in range(len(times)):
            self._store_step(*_NO_TUFTS)

    def _store_step(self, idx: np.ndarray, xy: np.ndarray, force: np.ndarray) -> None:
        """Keep one physics step's touching tufts (pad_contacts' arrays) for the tick's flush."""
        if self._steps == len(self._force):  # more steps than a tick's (a caller stepping on its own): apply now
            self.flush()
        self.step_force_n = ink_kernels.store_step(self._xy, self._force, self._steps, idx, xy, force)  # compiled
        self._touched_steps += 1 if idx.size else 0
        self._steps += 1

    # ------------------------------------------------------------------ per control tick
    def flush(self) -> float:
        """Apply the stored steps' removal to the ink field; returns the volume lifted (mm³)."""
        steps = self._steps
        if steps == 0:
            return 0.0
        self._steps = 0
        if self._touched_steps == 0:  # no tuft touched in any stored step: the last step's points are all NaN
            self._prev_xy[:] = np.nan
            return 0.0
        self._touched_steps = 0
        xy = self._xy[:steps]
        previous, self._prev_xy = self._prev_xy, xy[-1].copy()
        r0, r1, c0, c1, depth, direction = self.ink.step_tiles(xy, self._force[:steps], previous,
                                                               self._tile_half_from(*self._tile_at))
        return self.ink.remove_tiles(r0, r1, c0, c1, depth, direction) if depth.size else 0.0

    def _tick(self, world: SimWorld, dt: float) -> None:
        self.contact_force_n = self.step_force_n
        self.in_contact = self.step_force_n > 0.0
        if self.flush() > 0.0:
            self.lifted_steps += 1
            self.board.touch("ink_decal")
        self._tile_at = self._tile_frames()
