"""The world as a video shows it: ``touch_pair.xml`` plus ink, lights, marks and cameras.

Rendering only replays recorded angles (:func:`mujoco.mj_kinematics`), so the physics
settings of the run do not matter; the additions here are visual (no geom collides):

* an *ink sheet*: a plane on the paper's top face, textured with an image of the paper that
  :class:`InkSheet` draws the pen's contact trail into (one texture upload per frame,
  whatever the trail's length; the sheet moves with the paper when its height changes);
* marks A and B enlarged to 3 mm so they show at 320 x 240;
* a headlight, so the desk is not in the dark;
* fixed cameras (:data:`SLAVE_VIEW`, :data:`MASTER_VIEW`): the slave's shows the pen, the
  paper and both marks from the front left; the master's is the same view of the master.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from bilateral_il.sim.world import MJCF_PATH

#: The paper's half extents in x and y [m] (touch_pair.xml: an A4 sheet).
PAPER_HALF_M = (0.105, 0.1485)
INK_HALF_WIDTH_M = 0.0008
"""Half the width of the pen's line: about 2 mm wide, so it shows at 320 x 240."""


def ink_m_per_px(view_width_px: int) -> float:
    """Resolution of the ink texture for a view: about one texture pixel per screen pixel
    across the paper (which spans about 0.8 of the view's width), 0.4-2 mm per pixel.

    The texture is uploaded every frame while the pen draws (4.5 ms CPU a frame at 0.4 mm
    per pixel on llvmpipe, measured under load: nearly as much as rendering a 320 x 240
    view; 0.7 ms at 320 x 240's 0.82 mm), so it is no finer than the view can show.
    """
    return float(np.clip(2 * PAPER_HALF_M[0] / (view_width_px * 0.8), 0.0004, 0.002))


INK_RGB = (20, 30, 120)
PAPER_RGB = (247, 247, 242)
SHADOW_SIZE = 1024
"""Shadow map size (MuJoCo's default 4096 costs 25 ms a frame on llvmpipe)."""


@dataclass(frozen=True)
class View:
    """A fixed free camera: what it looks at [m, desk frame of the slave], from where [deg, m]."""

    lookat: tuple[float, float, float]
    azimuth_deg: float
    elevation_deg: float
    distance_m: float

    def camera(self) -> mujoco.MjvCamera:
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = self.lookat
        cam.azimuth, cam.elevation, cam.distance = self.azimuth_deg, self.elevation_deg, self.distance_m
        return cam


SLAVE_VIEW = View((0.13, 0.0, 0.05), 160.0, -42.0, 0.42)
#: The master stands 0.5 m along +y (touch_pair.xml); same view of it.
MASTER_VIEW = View((0.13, 0.5, 0.05), 160.0, -42.0, 0.42)


@dataclass
class RenderWorld:
    """The compiled visual model and the addresses a replay writes."""

    model: mujoco.MjModel
    data: mujoco.MjData
    qadr_slave: np.ndarray
    """qpos addresses of slave joints 1-3."""
    qadr_master: np.ndarray
    paper_mocap: int
    ink_texture: int

    def set_pose(self, theta_s: np.ndarray, theta_m: np.ndarray | None, paper_height_m: float) -> None:
        """Put the devices at the given angles ``(3,)`` and the paper's top at the height."""
        self.data.qpos[self.qadr_slave] = theta_s
        if theta_m is not None:
            self.data.qpos[self.qadr_master] = theta_m
        self.data.mocap_pos[self.paper_mocap, 2] = paper_height_m
        mujoco.mj_kinematics(self.model, self.data)


def build_render_world(m_per_px: float = 0.0004) -> RenderWorld:
    """Compile ``touch_pair.xml`` with the ink sheet (``m_per_px`` a texture pixel), marks,
    light and shadow settings."""
    spec = mujoco.MjSpec.from_file(str(MJCF_PATH))
    spec.visual.quality.shadowsize = SHADOW_SIZE
    spec.visual.headlight.ambient = [0.35, 0.35, 0.35]
    spec.visual.headlight.diffuse = [0.45, 0.45, 0.45]
    w, h = ink_texture_size(m_per_px)
    tex = spec.add_texture(name="ink", type=mujoco.mjtTexture.mjTEXTURE_2D, width=w, height=h, nchannel=3)
    tex.data = np.broadcast_to(np.array(PAPER_RGB, np.uint8), (h, w, 3)).tobytes()
    mat = spec.add_material(name="ink")
    roles = list(mat.textures)
    roles[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "ink"
    mat.textures = roles
    mat.texrepeat = [1.0, 1.0]
    mat.texuniform = False
    mat.specular = 0.1
    mat.emission = 0.3  # white paper under the overhead light, not grey
    paper = spec.body("paper")
    paper.add_geom(name="ink_sheet", type=mujoco.mjtGeom.mjGEOM_PLANE, material="ink",
                   size=[PAPER_HALF_M[0], PAPER_HALF_M[1], 0.01], pos=[0, 0, 0.0002],
                   contype=0, conaffinity=0)  # fmt: skip
    for name in ("mark_a", "mark_b"):
        site = spec.site(name)
        site.size = [0.003, 0.003, 0.003]
        site.pos = [site.pos[0], site.pos[1], 0.0]
    model = spec.compile()
    data = mujoco.MjData(model)

    def qadr(role: str) -> np.ndarray:
        ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"{role}_j{j}") for j in (1, 2, 3)]
        return model.jnt_qposadr[ids]

    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "paper")
    tex_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXTURE, "ink")
    return RenderWorld(model, data, qadr("slave"), qadr("master"), int(model.body_mocapid[body]), tex_id)


def ink_texture_size(m_per_px: float) -> tuple[int, int]:
    """(width, height) of the ink texture in pixels: the paper at ``m_per_px``."""
    return (int(round(2 * PAPER_HALF_M[0] / m_per_px)), int(round(2 * PAPER_HALF_M[1] / m_per_px)))


class InkSheet:
    """The pen's trail on the paper, drawn into the ink texture of a :class:`RenderWorld`.

    Points are in the slave's desk frame (x, y) [m]; the paper's centre is the paper body's
    position in touch_pair.xml. :meth:`draw` stamps a disc of :data:`INK_HALF_WIDTH_M` at every
    point (the record's 1 kHz samples are 0.1-0.2 mm apart while drawing, closer than a pixel).
    """

    def __init__(self, world: RenderWorld) -> None:
        m = world.model
        self._world = world
        self.width, self.height = int(m.tex_width[world.ink_texture]), int(m.tex_height[world.ink_texture])
        adr = int(m.tex_adr[world.ink_texture])
        size = self.width * self.height * 3
        self._pixels = m.tex_data[adr : adr + size].reshape(self.height, self.width, 3)  # a view
        body = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "paper")
        self._centre = m.body_pos[body][:2].copy()
        self.m_per_px = 2 * PAPER_HALF_M[0] / self.width
        r = max(1, int(round(INK_HALF_WIDTH_M / self.m_per_px)))
        dy, dx = np.mgrid[-r : r + 1, -r : r + 1]
        keep = dx**2 + dy**2 <= r * r + r  # a round stamp
        self._stamp = np.stack([dy[keep], dx[keep]], axis=1)
        self.dirty = False
        self.clear()

    def clear(self) -> None:
        self._pixels[...] = PAPER_RGB
        self.dirty = True

    def pixel_of(self, xy_m: np.ndarray) -> np.ndarray:
        """Texture pixel (row, column) ``(N, 2)`` of points ``(N, 2)`` [m] on the paper."""
        rel = (np.asarray(xy_m, float) - self._centre) / self.m_per_px
        # the plane's texture runs with +x along columns and +y against rows (checked in tests)
        col = np.floor(rel[:, 0] + self.width / 2).astype(int)
        row = np.floor(self.height / 2 - rel[:, 1]).astype(int)
        return np.stack([row, col], axis=1)

    def draw(self, xy_m: np.ndarray) -> None:
        """Ink at the points ``(N, 2)``; points off the paper leave no mark."""
        if len(xy_m) == 0:
            return
        px = (self.pixel_of(xy_m)[:, None, :] + self._stamp[None]).reshape(-1, 2)
        ok = (px[:, 0] >= 0) & (px[:, 0] < self.height) & (px[:, 1] >= 0) & (px[:, 1] < self.width)
        px = px[ok]
        self._pixels[px[:, 0], px[:, 1]] = INK_RGB
        self.dirty = True

    def inked(self) -> np.ndarray:
        """Mask ``(height, width)`` of the pixels that hold ink."""
        return np.all(self._pixels == INK_RGB, axis=-1)


def project(scene: mujoco.MjvScene, points_m: np.ndarray, width: int, height: int) -> np.ndarray:
    """Pixel (column, row) ``(N, 2)`` where the last rendered ``scene`` shows world points ``(N, 3)``.

    Pinhole projection with the scene's OpenGL camera (its frustum at the near plane); used
    by the tests to find the pen in a frame.
    """
    c0, c1 = scene.camera[0], scene.camera[1]  # the two eyes coincide without stereo
    pos = (np.array(c0.pos) + np.array(c1.pos)) / 2
    fwd, up = np.array(c0.forward), np.array(c0.up)
    right = np.cross(fwd, up)
    rel = np.asarray(points_m, float) - pos
    z = rel @ fwd
    xs, ys = c0.frustum_near * (rel @ right) / z, c0.frustum_near * (rel @ up) / z
    # frustum_width is 0 for a perspective camera: the renderer widens it by the aspect ratio
    half = c0.frustum_width or (c0.frustum_top - c0.frustum_bottom) / 2 * width / height
    col = (xs - (c0.frustum_center - half)) / (2 * half) * width
    row = (c0.frustum_top - ys) / (c0.frustum_top - c0.frustum_bottom) * height
    return np.stack([col, row], axis=1)
