"""One camera view of the world rendered in a spawned process of its own, while this process goes on.

On a CPU rasteriser most of a small frame's cost is the GL driver's work per drawn geom, done in the thread that
renders, and MuJoCo's render holds the GIL; so two views rendered by one process take the sum of their costs. A
`RemoteView` renders its view in a second process, on the other core, at the same time as this process renders
another view or steps the physics.

The process loads the world's model as it is when the view is made (saved as MJB: the reality profile's camera
already set), and for every frame gets what changes: the joint positions, and each decal texture whose stamp (its
version, and the shading camera's position where the view matters, as SimRenderer stamps it) moved since the last
frame, drawn by this process's DecalBoard, with the texels that can show (its footprint). Its poses are copied, not
computed again (after mj_step a renderer sees the kinematics of the step's start), and it leaves out the decals
that cannot show in its view as SimRenderer does (sim/decal_culling.py's DecalCuller), so the pixels are those an
in-process SimRenderer of the same size and settings gives at that moment. The spawn start method, as every process
that renders must (FACTS.md).
"""

from __future__ import annotations

import multiprocessing
import os
import tempfile
from pathlib import Path

import mujoco
import numpy as np

from wiper_sim.sim.camera import decal_board
from wiper_sim.sim.decal_culling import DecalCuller, DecalQuad
from wiper_sim.sim.world import SimWorld

# What mjv_updateScene reads of a frame's state: the poses this process's renderers see (after mj_step, those of the
# step's start), copied as they are so that both processes draw the same instant.
POSE_FIELDS = ("qpos", "xpos", "xmat", "xipos", "ximat", "geom_xpos", "geom_xmat", "site_xpos", "site_xmat",
               "cam_xpos", "cam_xmat", "light_xpos", "light_xdir", "subtree_com")
START_TIMEOUT_S = 120.0  # a spawned process's imports and GL context, on a loaded machine
FRAME_TIMEOUT_S = 120.0
CLOSE_WAIT_S = 10.0  # for a frame still in flight when the view closes


class RemoteViewError(RuntimeError):
    pass


def _serve(conn, model_path: str, width: int, height: int, offsamples: int, shadowsize: int,
           reflection: bool, decals: dict[str, tuple[int, int, int]]) -> None:
    """The view's process: load the model, make the renderer, then render each frame it is sent. `decals`: name ->
    (geom id, mesh id, texture id) of each decal quad."""
    try:
        model = mujoco.MjModel.from_binary_path(model_path)
        model.vis.quality.offsamples = offsamples
        model.vis.quality.shadowsize = shadowsize
        data = mujoco.MjData(model)
        renderer = mujoco.Renderer(model, height, width)
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = bool(reflection)
        culler = DecalCuller({name: DecalQuad(model, mesh, tex) for name, (_, mesh, tex) in decals.items()},
                             {geom: name for name, (geom, _, _) in decals.items()})
        footprints = {}  # of each decal texture as uploaded here
    except Exception as exc:  # reported to the parent, which raises it
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", None))
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            break
        if message is None:
            break
        try:
            poses, camera, textures = message
            for name, values in poses.items():
                getattr(data, name)[...] = values
            for name, (tex, values, footprint) in textures.items():
                adr = model.tex_adr[tex]
                model.tex_data[adr:adr + values.size] = values
                renderer._gl_context.make_current()
                mujoco.mjr_uploadTexture(model, renderer._mjr_context, tex)
                footprints[name] = footprint
            renderer.update_scene(data, camera=camera)
            culled = culler.cull(renderer.scene, footprints, width, height, renderer._mjr_context.shadowSize)
            conn.send(("image", (renderer.render(), culled)))
        except Exception as exc:
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
            break
    renderer.close()


class RemoteView:
    """A view (width x height px) of `world` rendered by a process of its own: `request(camera)` sends the frame's
    state and returns at once, `result()` waits for the image (H, W, 3 uint8). One request at a time.

    `render` settings: `offsamples` and `shadowsize` (sim.scene.RENDER_PROFILES' keys), `reflection` (the mirror's
    reflection pass). `decal_view_camera`: the camera whose position shades a view-dependent decal (None: the camera
    being rendered), as SimRenderer.decal_view_camera."""

    def __init__(self, world: SimWorld, width: int, height: int, offsamples: int = 0, shadowsize: int = 0,
                 reflection: bool = True, decal_view_camera: str | None = None):
        self.world = world
        self.board = decal_board(world)
        self.reflection = bool(reflection)
        self.decal_view_camera = decal_view_camera
        self._sent: dict[str, object] = {}  # each decal's stamp as last sent
        self.culled: list[str] = []  # the decals the last frame left out (as SimRenderer.culled)
        self._pending = False
        handle, path = tempfile.mkstemp(prefix="wiper_view_", suffix=".mjb")
        os.close(handle)
        self._model_path = Path(path)
        mujoco.mj_saveModel(world.model, str(self._model_path), None)
        ctx = multiprocessing.get_context("spawn")
        self._conn, child = ctx.Pipe(duplex=True)
        cell = world.cell
        decals = {name: (gid, int(cell.decal_meshes[name]), int(cell.decal_textures[name]))
                  for gid, name in self.board.quad_geoms.items()}
        self._proc = ctx.Process(target=_serve, args=(child, str(self._model_path), int(width), int(height),
                                                      int(offsamples), int(shadowsize), bool(reflection), decals),
                                 name="wiper-sim-view", daemon=True)
        self._proc.start()
        child.close()
        try:
            kind, value = self._receive(START_TIMEOUT_S, "start")
        except RemoteViewError as exc:
            ended = self._proc.exitcode is not None
            self.close()
            if not ended:
                raise
            raise RemoteViewError(f"{exc} while starting; it is spawned, so it imports the main script again: a "
                                  "script must start its work under `if __name__ == \"__main__\":`") from None
        except BaseException:
            self.close()
            raise
        if kind != "ready":
            self.close()
            raise RemoteViewError(f"the view's render process could not start: {value}")

    def _receive(self, timeout_s: float, what: str):
        if not self._conn.poll(timeout_s):
            raise RemoteViewError(f"the view's render process did not {what} within {timeout_s:g} s "
                                  f"(exit code {self._proc.exitcode})")
        try:
            return self._conn.recv()
        except (EOFError, OSError):
            raise self._ended() from None

    def _ended(self) -> RemoteViewError:
        self._proc.join(5.0)
        return RemoteViewError(f"the view's render process ended (exit code {self._proc.exitcode})")

    def _changed_textures(self, camera: str | int) -> dict[str, tuple[int, np.ndarray, object]]:
        """name -> (texture id, its texels, its footprint) of each decal whose stamp moved since it was last sent."""
        model = self.world.model
        shading = camera if self.decal_view_camera is None else self.decal_view_camera
        out = {}
        for name, stamp, tex in self.board.written(self._sent, shading):
            adr = model.tex_adr[tex]
            size = model.tex_height[tex] * model.tex_width[tex] * model.tex_nchannel[tex]
            out[name] = (int(tex), model.tex_data[adr:adr + size].copy(), self.board.footprints[name])
            self._sent[name] = stamp
        return out

    def request(self, camera: str | int) -> None:
        """Send the frame of `camera` now (the world's poses and the decals that changed)."""
        if self._pending:
            raise RemoteViewError("a frame is still pending: call result() first")
        data = self.world.data
        message = ({name: getattr(data, name).copy() for name in POSE_FIELDS}, camera,
                   self._changed_textures(camera))
        try:
            self._conn.send(message)
        except OSError:  # BrokenPipeError among them
            raise self._ended() from None
        self._pending = True

    def result(self) -> np.ndarray:
        """The image of the frame last requested (waits for it)."""
        if not self._pending:
            raise RemoteViewError("no frame was requested")
        self._pending = False
        kind, value = self._receive(FRAME_TIMEOUT_S, "render a frame")
        if kind != "image":
            raise RemoteViewError(f"the view's render process failed: {value}")
        image, self.culled = value
        return image

    def render(self, camera: str | int) -> np.ndarray:
        self.request(camera)
        return self.result()

    def close(self) -> None:
        try:
            if self._pending and self._proc.is_alive() and self._conn.poll(CLOSE_WAIT_S):
                # A frame still in flight is taken first: the process may be waiting to send it, and would not
                # read the request to stop.
                try:
                    self._conn.recv()
                except (EOFError, OSError):
                    pass
            self._pending = False
            if self._proc.is_alive():
                try:
                    self._conn.send(None)
                except OSError:
                    pass
                self._proc.join(10.0)
            if self._proc.is_alive():
                self._proc.kill()
                self._proc.join(5.0)
        finally:
            self._conn.close()
            self._model_path.unlink(missing_ok=True)
