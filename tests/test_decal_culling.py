"""A frame leaves out the decals that cannot show in it, and its pixels stay what they were, bit for bit."""

import mujoco
import numpy as np
import pytest

from wiper_sim.config import load_scenario
from wiper_sim.robot.motion import cross_spray_path
from wiper_sim.sim.backend import SimBackend
from wiper_sim.sim.camera import SimRenderer
from wiper_sim.sim.decal_culling import outside_frustum, sample_margin_texels, texel_footprint
from wiper_sim.sim.mist import spray_path
from wiper_sim.trial.poses import EstimatedPlane, scoring_views, spray_start_pose


def test_a_footprint_covers_the_texels_that_show_with_runs_of_tiles():
    rgba = np.zeros((40, 50, 4), np.uint8)
    assert texel_footprint(rgba) is None
    rgba[10:13, 20:31, 3] = 1      # tiles (1, 2) and (1, 3) of 8 texels
    rgba[25, 5, 3] = 255           # tile (3, 0)
    rgba[38, 45:50, 3] = 7         # the last tile of the last row, cut short by the texture's edge: (4, 5)
    rgba[33, 9, 3] = 2             # (4, 1): a run of its own beside (4, 5)
    assert texel_footprint(rgba).tolist() == [[10, 13, 20, 31], [25, 26, 5, 6], [33, 34, 9, 10], [38, 39, 45, 50]]
    assert texel_footprint(rgba, tile_texels=1).shape == (3 + 1 + 1 + 1, 4)  # a row of texels each, and its runs
    assert texel_footprint(np.zeros((40, 50, 3), np.uint8)).tolist() == [[0, 40, 0, 50]]  # no alpha: all of it
    # Every texel that shows lies in a rectangle, and each rectangle is the box of the texels that show in it.
    texels = np.random.default_rng(3).random((61, 77)) > 0.995
    rgba = np.zeros((61, 77, 4), np.uint8)
    rgba[..., 3] = texels * 9
    covered = np.zeros_like(texels)
    for row0, row1, col0, col1 in texel_footprint(rgba):
        covered[row0:row1, col0:col1] = True
        inside = texels[row0:row1, col0:col1]
        assert inside[0].any() and inside[-1].any() and inside[:, 0].any() and inside[:, -1].any()
    assert not (texels & ~covered).any()
    with pytest.raises(ValueError, match=r"\(height, width, 3 or 4\)"):
        texel_footprint(np.zeros((40, 50), np.uint8))


def _camera(fovy_half_rad=0.4):
    camera = mujoco.MjvGLCamera()
    camera.pos[:] = (0.0, 0.0, 0.0)
    camera.forward[:] = (1.0, 0.0, 0.0)
    camera.up[:] = (0.0, 0.0, 1.0)
    camera.frustum_near, camera.frustum_far = 0.01, 10.0
    camera.frustum_bottom, camera.frustum_top = -0.01 * np.tan(fovy_half_rad), 0.01 * np.tan(fovy_half_rad)
    camera.frustum_center, camera.frustum_width = 0.0, 0.0
    return camera


def test_points_beyond_one_face_of_the_frustum_are_out_of_view():
    camera = _camera()
    square = np.array([[1.0, -0.1, -0.1], [1.0, 0.1, -0.1], [1.0, 0.1, 0.1], [1.0, -0.1, 0.1]])
    assert not outside_frustum(square, camera, 16 / 9)
    assert outside_frustum(square - [2.0, 0.0, 0.0], camera, 16 / 9)        # behind the eye
    assert outside_frustum(square + [0.0, 0.0, 0.6], camera, 16 / 9)        # above the top face (tan 0.4 = 0.42)
    assert not outside_frustum(square + [0.0, 0.0, 0.5], camera, 16 / 9)    # its lower edge still in view
    # Across the faces but not beyond any one of them: a polygon spanning the view is in it.
    wide = np.array([[1.0, -5.0, 0.0], [1.0, 5.0, 0.0], [1.0, 5.0, 0.01], [1.0, -5.0, 0.01]])
    assert not outside_frustum(wide, camera, 16 / 9)
    # Right of the view (x / depth > aspect x tan 0.4 = 0.75), the right is -y for a camera looking along +x, z up.
    assert outside_frustum(square + [0.0, -0.9, 0.0], camera, 16 / 9)
    # Several polygons: out of view when each is beyond a face, whichever face that is (left and right here).
    beside = np.stack([square + [0.0, -0.9, 0.0], square + [0.0, 0.9, 0.0]])
    assert outside_frustum(beside, camera, 16 / 9)
    assert not outside_frustum(np.concatenate([beside, square[None]]), camera, 16 / 9)


def test_the_sample_margin_grows_with_the_mip_level_and_gives_up_at_grazing_views():
    normal = np.array([0.0, 0.0, 1.0])
    corners = np.array([[-0.05, -0.05, 0.0], [0.05, -0.05, 0.0], [0.05, 0.05, 0.0], [-0.05, 0.05, 0.0]])
    pixel_rad = 0.8 / 720  # a 46 deg field over 720 rows
    close = sample_margin_texels(corners, normal, np.array([0.0, 0.0, 0.2]), 0.001, pixel_rad)
    far = sample_margin_texels(corners, normal, np.array([0.0, 0.0, 3.0]), 0.001, pixel_rad)
    assert close == 1   # 0.5 texel a pixel: magnified, the linear filter reads a texel's neighbours
    assert far > close
    assert sample_margin_texels(corners, normal, np.array([3.0, 0.0, 0.001]), 0.001, pixel_rad) is None


@pytest.fixture(scope="module")
def cell_views():
    """Frames of the default cell rendered with and without culling: dry, with the cross sprayed, and at the
    stain, each with the decals the culled frame left out."""
    scenario = load_scenario(None, ["camera.noise_std=0", "camera.motion_blur=false"])
    backend = SimBackend(scenario)
    world, arm = backend.world, backend.arm
    stage = world.cell.world_T_stage
    full = SimRenderer(world, scenario.camera.width, scenario.camera.height)
    full.cull_decals = False
    culled = backend.camera.renderer
    camera_id = backend.camera.camera_id

    def both():
        image = culled.render(camera_id)
        return image, full.render(camera_id), list(culled.culled)

    start = spray_start_pose(stage, 0.1)
    arm.reset_to(arm.solve_ik(start, "nozzle"))
    views = {"dry": both()}
    path = cross_spray_path(start, 0.05, scenario.spray.one_way_time_s, scenario.spray.reciprocations)
    spray_path(backend.mist, path, world.world_T_plate(), dt_s=0.01)
    backend.mist_layer._wet = True
    world.decals.touch("mist_decal")
    views["wet"] = both()
    plane = EstimatedPlane.from_normal(stage, [1.0, 0.0, 0.0])
    view, _ = next(scoring_views(plane, scenario, arm, backend.camera.intrinsics, []))
    arm.reset_to(arm.solve_ik(view, "camera"))
    views["stain"] = both()
    full.close()
    backend.close()
    return views


def test_a_culled_frame_is_the_full_frame_bit_for_bit(cell_views):
    for name, (image, reference, _) in cell_views.items():
        assert np.array_equal(image, reference), f"{name}: {(image != reference).any(axis=2).sum()} pixels differ"


def test_frames_leave_out_the_dry_mist_and_the_unseen_stain_and_draw_the_rest(cell_views):
    assert set(cell_views["dry"][2]) == {"mist_decal", "ink_decal"}  # no mist yet; the stain is 60 mm below
    assert cell_views["wet"][2] == ["ink_decal"]
    assert "ink_decal" not in cell_views["stain"][2]
    # The decals left out mattered for the cost, not the picture: the stain's view shows blue ink.
    image = cell_views["stain"][0].astype(int)
    assert ((image[..., 2] - image[..., 0]) > 40).mean() > 0.02


def test_the_decals_are_found_again_when_the_scene_lays_its_geoms_out_differently():
    # The renderer remembers where the decals sat in the scene; hiding a geom group before them moves them.
    scenario = load_scenario(None, ["camera.width=160", "camera.height=90", "camera.noise_std=0"])
    backend = SimBackend(scenario)
    try:
        world = backend.world
        renderer = SimRenderer(world, 160, 90)
        camera_id = backend.camera.camera_id
        renderer.render(camera_id)
        assert "mist_decal" in renderer.culled  # dry
        before = dict((name, k) for k, name in renderer._culler._slots)
        renderer.renderer._scene_option.geomgroup[0] = 0  # the floor and the stage's group-0 geoms go
        fresh = SimRenderer(world, 160, 90)
        fresh.renderer._scene_option.geomgroup[0] = 0
        image = renderer.render(camera_id)
        after = dict((name, k) for k, name in renderer._culler._slots)
        assert after != before and set(after) == {"mist_decal", "ink_decal"}
        assert np.array_equal(image, fresh.render(camera_id)) and renderer.culled == fresh.culled
        fresh.close()
        scene = renderer.renderer.scene
        for name, k in after.items():
            assert scene.geoms[k].objid == world.cell.ids[f"geom:{name}"]
        renderer.close()
    finally:
        backend.close()


def test_a_renderer_that_draws_shadows_leaves_no_decal_out():
    # Every geom casts a shadow, seen or not: with a shadow map the dry film stays in, here and in a remote view.
    from wiper_sim.sim.remote_view import RemoteView

    backend = SimBackend(load_scenario(None, ["camera.width=160", "camera.height=90"]), with_ink=False)
    try:
        world = backend.world
        plain = SimRenderer(world, 160, 90)
        plain.render("gripper_camera")
        assert plain.culled == ["mist_decal"]
        quality = world.model.vis.quality
        saved, quality.shadowsize = quality.shadowsize, 1024
        try:
            shadowed = SimRenderer(world, 160, 90)
        finally:
            quality.shadowsize = saved
        shadowed.render("gripper_camera")
        assert shadowed.culled == []
        remote = RemoteView(world, 160, 90, shadowsize=1024)
        try:
            remote.render("gripper_camera")
            assert remote.culled == []
        finally:
            remote.close()
        for renderer in (plain, shadowed):
            renderer.close()
    finally:
        backend.close()
