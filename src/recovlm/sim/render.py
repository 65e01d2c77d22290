"""MuJoCo's offscreen renderer with a segmentation read-out made for lookups.

Everything recovlm reads from a segmentation asks one question: which geom does each pixel
show? (The oracle detector's boxes, the tapes the grasp measures, the surfaces a scene
variation culls.) ``mujoco.Renderer`` answers a wider one, an (object id, object type) pair per
pixel, by decoding the id colours with a two-channel fancy index over the whole frame and
flipping the two-channel result. :meth:`OffscreenRenderer.geom_ids` reads the same pixels (the
same ``mjr_render`` with the same id colours, the same ``mjr_readPixels``) and decodes them with
one table lookup into a geom id per pixel, -1 where no geom is seen: the same answer (a test
compares the two) for a sixth less CPU per segmentation (19.2 -> 16.2 ms, grasp-3d's side
camera, llvmpipe: ``benchmarks/bench_segmentation.py``; drawing the frame is the rest).

RGB frames are ``mujoco.Renderer``'s own. :func:`write_gif` writes rendered frames as the
animated GIFs the report shows (an episode's saved frames, a trial's executed plan).
"""

from __future__ import annotations

import os
from pathlib import Path

import mujoco
import numpy as np

_GEOM = int(mujoco.mjtObj.mjOBJ_GEOM)
#: the three colour bytes of a pixel and a zero byte, read as one little-endian integer
_ID_DTYPE = np.dtype("<u4")


class OffscreenRenderer(mujoco.Renderer):
    """``mujoco.Renderer`` plus :meth:`geom_ids` (MuJoCo is pinned, so the renderer's
    internals it uses, its scene, viewport and contexts, are the ones this was written for)."""

    def geom_ids(self) -> np.ndarray:
        """Per pixel (H x W, int32), the id of the geom it shows, or -1 (background, or an
        object that is not a geom), for the scene last given to :meth:`update_scene`."""
        scene, h, w = self._scene, self._height, self._width
        flags = scene.flags.copy()
        scene.flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
        scene.flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        try:
            if self._mjr_context is None:
                raise RuntimeError("geom_ids cannot be called after close.")
            if self._gl_context:
                self._gl_context.make_current()
            mujoco.mjr_render(self._rect, scene, self._mjr_context)
            rgb = np.empty((h, w, 3), dtype=np.uint8)
            mujoco.mjr_readPixels(rgb, None, self._rect, self._mjr_context)
        finally:
            np.copyto(scene.flags, flags)
        # a geom's id colour is its segid + 1 (0: nothing drawn), red the lowest byte
        packed = np.zeros((h, w, 4), dtype=np.uint8)
        packed[..., :3] = rgb
        colour = packed.view(_ID_DTYPE)[..., 0]
        table = np.full(scene.ngeom + 1, -1, dtype=np.int32)
        for g in scene.geoms[: scene.ngeom]:
            if g.segid != -1 and g.objtype == _GEOM:
                table[g.segid + 1] = g.objid
        rows = colour[::-1] if self._gl_context else colour  # GL's first row is the bottom one
        return np.take(table, rows)


#: colours of a GIF frame's own palette: 128 chosen by octree keep the small saturated key
#: elements (a red marker of a few pixels) that one palette for the whole GIF loses
GIF_COLOURS = 128


def write_gif(path: Path, images: list[np.ndarray], frame_s: float) -> None:
    """``images`` as an animated GIF at ``path``, ``frame_s`` seconds a frame, written whole
    or not at all. Each frame has its own palette and no dithering: a third of the bytes of
    dithered frames (rendered scenes are smooth gradients, which dithering turns into noise
    that does not compress)."""
    from PIL import Image

    path = Path(path)
    frames = [Image.fromarray(np.ascontiguousarray(im[..., :3])).quantize(
        GIF_COLOURS, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
        for im in images]
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    frames[0].save(tmp, "GIF", save_all=True, append_images=frames[1:],
                   duration=int(1000 * frame_s), loop=0, optimize=True)
    tmp.replace(path)
