"""Which of the plate's decals a view can leave out, because it would not change one pixel.

A decal (the mist film, the ink stain) is a textured quad over the whole plate face, and MuJoCo draws a
transparent geom four times a frame (front to back and back to front, in the mirror's reflection pass and in the
regular pass). On a CPU rasteriser each decal costs about a quarter of a 1280x720 frame, although most of its texture
is fully transparent: during the dry reference scan the mist texture is empty, and the ink stain lies outside the
camera's view until the scoring view. A fragment whose texture alpha is 0 blends to exactly what was there
(src x 0 + dst x 1), so a decal may be left out of a frame when no texel with alpha above 0 can reach the frame:

- `texel_footprint`: the texels whose alpha is above 0, as a few rectangles (runs of TILE_TEXELS-square tiles
  holding any, one row of tiles at a time), so that a stain's outline and the mist's two arms are followed, not
  their bounding box;
- `DecalQuad.outside_view`: each rectangle, grown by the texels a linear or mipmapped sample near it can read in
  this view (`sample_margin_texels`: 1 where the camera magnifies the texture, more for coarser mip levels), lies
  outside the rendering camera's frustum: all its corners beyond one face (`outside_frustum`). The corners are
  taken a little in front of and behind the plate, so that the test also holds for the decal's image in the mirror
  (as far behind the mirror's face as the decal is in front of it).

Left out means drawn as nothing (`DecalCuller` sets the scene geom's type to mjGEOM_NONE after the scene update, for
sim/camera.py's renderers and a remote view's process alike), so the order MuJoCo sorts the other transparent geoms
in does not move. Shadows (the quality profile) are cast by every geom, seen or not, so a renderer with shadows
leaves nothing out.
"""

from __future__ import annotations

import mujoco
import numpy as np

# The corners are tested this far in front of and behind the decal (m): the decals lie 0.1 and 0.3 mm in front of
# the mirror face (scene.DECAL_GAP_M), their images as far behind.
MIRROR_SLAB_M = 0.0005
# Frustum faces are widened by this share of their slope before the test (float rounding of the GL camera).
FRUSTUM_SLACK = 1e-3
# Past this margin (texels: a view that samples coarse mip levels of the decal, far away or grazing) nothing is left
# out.
MAX_MARGIN_TEXELS = 64
# The footprint's tiles (texels a side): 8 mm on the default 1 mm grid, a few dozen rectangles for the mist's cross.
TILE_TEXELS = 8

# (N, 4) int rows of (row0, row1, col0, col1), half-open, in texels; None: nothing shows.
Footprint = np.ndarray | None


def texel_footprint(rgba: np.ndarray, tile_texels: int = TILE_TEXELS) -> Footprint:
    """The texels of an (H, W, C) uint8 texture that can show anything, as rectangles covering every texel whose
    alpha is above 0: in each row of `tile_texels`-square tiles, one rectangle for each run of tiles that hold any,
    the bounding box of those texels in it. The whole texture without an alpha channel (an opaque decal); None when
    every texel is transparent."""
    if rgba.ndim != 3 or rgba.shape[2] not in (3, 4):
        raise ValueError(f"decal texture of shape {rgba.shape}: expected (height, width, 3 or 4)")
    height, width = rgba.shape[:2]
    if rgba.shape[2] == 3:
        return np.array([[0, height, 0, width]])
    t = int(tile_texels)
    shows = np.zeros((-(-height // t) * t, -(-width // t) * t), bool)
    shows[:height, :width] = rgba[..., 3] > 0
    tiles = shows.reshape(shows.shape[0] // t, t, shows.shape[1] // t, t).any(axis=(1, 3))
    if not tiles.any():
        return None
    # Runs of occupied tiles along each row of tiles: where a row's padded occupancy steps up and down.
    steps = np.diff(np.pad(tiles, ((0, 0), (1, 1))).astype(np.int8), axis=1)
    tile_row, start_col = np.nonzero(steps == 1)
    _, end_col = np.nonzero(steps == -1)  # row-major order pairs each run's start with its end
    rectangles = []
    for row, col0, col1 in zip(tile_row * t, start_col * t, end_col * t):
        # Each run's rectangle shrunk to the texels in it that show, so that tiles never widen the footprint.
        block = shows[row:row + t, col0:col1]
        rows, cols = np.flatnonzero(block.any(axis=1)), np.flatnonzero(block.any(axis=0))
        rectangles.append((row + rows[0], row + rows[-1] + 1, col0 + cols[0], col0 + cols[-1] + 1))
    return np.array(rectangles, dtype=int)


class DecalQuad:
    """One decal's quad mesh: four corners whose texture coordinates are 0 or 1 (u along the texture's columns,
    v down its rows). The quad is flat, so a point on it is an affine function of its (u, v)."""

    def __init__(self, model: mujoco.MjModel, mesh_id: int, texture_id: int):
        self.texture_shape = (int(model.tex_height[texture_id]), int(model.tex_width[texture_id]))
        first, count = int(model.mesh_vertadr[mesh_id]), int(model.mesh_vertnum[mesh_id])
        vert = np.array(model.mesh_vert[first:first + count], dtype=float)
        first_tc, count_tc = int(model.mesh_texcoordadr[mesh_id]), int(model.mesh_texcoordnum[mesh_id])
        texcoord = np.array(model.mesh_texcoord[first_tc:first_tc + count_tc], dtype=float)
        faces = slice(int(model.mesh_faceadr[mesh_id]), int(model.mesh_faceadr[mesh_id] + model.mesh_facenum[mesh_id]))
        if not (count == 4 and count_tc == 4 and np.array_equal(model.mesh_face[faces], model.mesh_facetexcoord[faces])
                and np.isin(texcoord, (0.0, 1.0)).all()):
            raise ValueError(f"mesh {model.mesh(mesh_id).name!r}: a decal quad needs 4 corners whose texture "
                             "coordinates are 0 or 1, shared by vertex and texture index")
        self._uv_to_point, *_ = np.linalg.lstsq(np.column_stack([texcoord, np.ones(4)]), vert, rcond=None)
        normal = np.cross(vert[1] - vert[0], vert[2] - vert[0])
        self.normal = normal / np.linalg.norm(normal)
        height, width = self.texture_shape
        # The larger side of a texel on the quad (m).
        self.texel_m = max(np.linalg.norm(self._uv_to_point[0]) / width, np.linalg.norm(self._uv_to_point[1]) / height)

    def corners(self, rectangles: np.ndarray, margin_texels: int = 0) -> np.ndarray:
        """(N, 4, 3): the corners of each of the (N, 4) texel rectangles (row0, row1, col0, col1) grown by
        `margin_texels` (kept on the texture), on the quad (geom frame, m)."""
        height, width = self.texture_shape
        rect = np.asarray(rectangles, dtype=float).reshape(-1, 4)
        v0 = np.maximum(rect[:, 0] - margin_texels, 0) / height
        v1 = np.minimum(rect[:, 1] + margin_texels, height) / height
        u0 = np.maximum(rect[:, 2] - margin_texels, 0) / width
        u1 = np.minimum(rect[:, 3] + margin_texels, width) / width
        uv1 = np.stack([np.stack([u0, v0, np.ones_like(u0)], -1), np.stack([u1, v0, np.ones_like(u0)], -1),
                        np.stack([u1, v1, np.ones_like(u0)], -1), np.stack([u0, v1, np.ones_like(u0)], -1)], axis=1)
        return uv1 @ self._uv_to_point

    def outside_view(self, footprint: Footprint, world_R_geom: np.ndarray, world_p_geom: np.ndarray,
                     camera: mujoco.MjvGLCamera, width_px: int, height_px: int) -> bool:
        """Whether nothing of the decal (its texels in `footprint`, the geom at that pose) can reach a frame of
        `camera` (the scene's GL camera) rendered at width_px x height_px."""
        if footprint is None:
            return True
        if camera.orthographic:
            return False
        eye = np.array(camera.pos, dtype=float)
        rect = np.asarray(footprint)
        box = [rect[:, 0].min(), rect[:, 1].max(), rect[:, 2].min(), rect[:, 3].max()]
        bare = self.corners(box)[0] @ world_R_geom.T + world_p_geom
        margin = sample_margin_texels(bare, world_R_geom @ self.normal, eye, self.texel_m,
                                      (camera.frustum_top - camera.frustum_bottom) / camera.frustum_near / height_px)
        if margin is None:
            return False
        grown = self.corners(rect, margin)
        slab = np.concatenate([grown + MIRROR_SLAB_M * self.normal, grown - MIRROR_SLAB_M * self.normal], axis=1)
        return outside_frustum(slab @ world_R_geom.T + world_p_geom, camera, width_px / height_px)


def sample_margin_texels(corners_world: np.ndarray, normal_world: np.ndarray, eye_world: np.ndarray, texel_m: float,
                         pixel_rad: float) -> int | None:
    """Texels around a decal's showing rectangle (corners in the world, m) that a frame's texture samples can read:
    1 where the camera magnifies the texture (a linear sample reads the texels whose centres lie within one texel
    of it, so a texel reaches half a texel past its edge), 2^(ceil(lod) + 2) for mip level `lod`; None past
    MAX_MARGIN_TEXELS. `pixel_rad` is the angle a pixel subtends at the image's centre (the largest anywhere in the
    image).

    A pixel's footprint on the plane at a point r from the eye is at most r * pixel_rad / cos(incidence), and
    r / cos(incidence) = r^2 / h (h: the eye's distance from the plane), largest at a corner; twice that bounds the
    rasteriser's level of detail, which it takes from the texture coordinates' screen derivatives."""
    rel = corners_world - eye_world
    height_m = abs(float(rel[0] @ normal_world))
    if height_m < 1e-9:
        return None
    texels_per_pixel = 2.0 * float((rel * rel).sum(axis=1).max()) / height_m * pixel_rad / texel_m
    if texels_per_pixel <= 1.0:
        return 1
    margin = 2 ** (int(np.ceil(np.log2(texels_per_pixel))) + 2)
    return margin if margin <= MAX_MARGIN_TEXELS else None


def outside_frustum(points_world: np.ndarray, camera: mujoco.MjvGLCamera, aspect: float) -> bool:
    """Whether all `points_world` (N, 3) lie beyond one face of the perspective frustum MuJoCo renders `camera`
    with in a viewport of width/height `aspect` (mjr_render's setView): a convex polygon with its corners there
    is out of view. Each face is a half-space, so the test holds for points behind the eye too. With (P, N, 3)
    points: whether each of the P polygons is out of view (each beyond a face of its own)."""
    forward = np.array(camera.forward, dtype=float)
    up = np.array(camera.up, dtype=float)
    rel = points_world - np.array(camera.pos, dtype=float)
    depth, x, y = rel @ forward, rel @ np.cross(forward, up), rel @ up
    near = float(camera.frustum_near)
    halfwidth = float(camera.frustum_width) or 0.5 * aspect * (camera.frustum_top - camera.frustum_bottom)
    # The side faces pass through the eye: x / depth within [left, right], y / depth within [bottom, top].
    left, right = (camera.frustum_center - halfwidth) / near, (camera.frustum_center + halfwidth) / near
    bottom, top = camera.frustum_bottom / near, camera.frustum_top / near
    slack = FRUSTUM_SLACK * (abs(left) + abs(right) + abs(bottom) + abs(top) + 1.0)
    beyond = ((depth < near).all(-1) | (depth > camera.frustum_far).all(-1)
              | (x < (left - slack) * depth).all(-1) | (x > (right + slack) * depth).all(-1)
              | (y < (bottom - slack) * depth).all(-1) | (y > (top + slack) * depth).all(-1))
    return bool(np.all(beyond))


class DecalCuller:
    """Leaves out of an updated scene each decal whose showing texels lie outside its view.

    `quads`: decal name -> DecalQuad; `quad_geoms`: the decals' geom ids -> name. `cull` is given the footprints of
    the textures as uploaded into the context that will render the scene (name -> Footprint; a decal not among them
    is drawn)."""

    def __init__(self, quads: dict[str, DecalQuad], quad_geoms: dict[int, str]):
        self.quads = quads
        self.quad_geoms = quad_geoms
        self._slots: list[tuple[int, str]] | None = None  # where the decal geoms sat in the last updated scene

    def cull(self, scene: mujoco.MjvScene, footprints: dict[str, Footprint], width_px: int, height_px: int,
             shadow_size: int) -> list[str]:
        """Set each decal that cannot show in a width_px x height_px frame of `scene` to mjGEOM_NONE (after
        mjv_updateScene); returns their names. `shadow_size`: the rendering context's shadow map size; with shadows
        drawn nothing is left out (every geom casts one, seen or not)."""
        if scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] and shadow_size > 0:
            return []
        geom_ids = {gid: name for gid, name in self.quad_geoms.items() if name in footprints}
        if not geom_ids:
            return []
        camera = mujoco.mjv_averageCamera(scene.camera[0], scene.camera[1])
        culled = []
        for k, name in self._decal_slots(scene, geom_ids):
            geom = scene.geoms[k]
            if not self.quads[name].outside_view(
                    footprints[name], np.asarray(geom.mat, dtype=float).reshape(3, 3),
                    np.asarray(geom.pos, dtype=float), camera, width_px, height_px):
                continue
            geom.type = mujoco.mjtGeom.mjGEOM_NONE
            culled.append(name)
        return culled

    def _decal_slots(self, scene: mujoco.MjvScene, geom_ids: dict[int, str]) -> list[tuple[int, str]]:
        """(index in the scene, decal) of each decal geom in the updated scene. mjv_updateScene lays the model's
        geoms out in the same order every frame, so the slots found once are checked, not searched for again
        (a search reads every scene geom through Python: ~100 of them)."""
        slots = self._slots
        if slots is not None and len(slots) == len(geom_ids) and all(
                k < scene.ngeom and scene.geoms[k].objtype == mujoco.mjtObj.mjOBJ_GEOM
                and geom_ids.get(scene.geoms[k].objid) == name for k, name in slots):
            return slots
        slots = []
        for k in range(scene.ngeom):
            geom = scene.geoms[k]
            name = geom_ids.get(geom.objid) if geom.objtype == mujoco.mjtObj.mjOBJ_GEOM else None
            if name is not None:
                slots.append((k, name))
        self._slots = slots
        return slots
