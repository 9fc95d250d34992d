"""Rendered sample frames on disk: PNG files and their ground truth (``magman vision render``).
"""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING

from magman.outputs import make_output_dir, write_atomic
from magman.vision.appearance import BallLook, default_looks
from magman.vision.pinhole import PinholeCamera
from magman.vision.render import Renderer
from magman.vision.scenes import sample_scenes

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

def render_samples(out_dir: str | Path, n: int, seed: int = 0, n_balls: int = 1,
                   region: str = "any", looks: Sequence[BallLook] | None = None,
                   renderer: Renderer | None = None, max_speed: float = 0.4,
                   progress: Callable[[int, int], None] | None = None) -> Path:
    """Render ``n`` random frames to PNG files plus ``truth.json`` (for ``magman vision render``).

    Writes ``frame_0000.png`` ... and ``truth.json`` with the camera
    (:meth:`PinholeCamera.to_dict`), surface, options, looks and, per frame, the
    file name and :meth:`RenderedFrame.to_dict`.  Frame k uses noise seed
    ``seed + k``; scenes come from :func:`sample_scenes` with ``seed``, on the
    renderer's surface, with speeds up to ``max_speed`` [m/s].
    ``renderer`` holds the camera, surface and options (default:
    ``Renderer(PinholeCamera.overhead())``).  ``progress(done, n)`` is called
    after every frame.  The folder is created only when the first frame is ready.

    Returns
    -------
    Path
        The ``truth.json`` path.
    """
    import cv2
    out = Path(out_dir)
    ren = Renderer(PinholeCamera.overhead()) if renderer is None else renderer
    cam, surf = ren.camera, ren.surface
    lks = default_looks(n_balls) if looks is None else list(looks)
    frames = []
    for k, (c, q, v) in enumerate(sample_scenes(n, lks, region, seed, surf, max_speed)):
        fr = ren.render(c, lks, q, v, seed=seed + k)
        if k == 0:
            make_output_dir(out)
        name = f"frame_{k:04d}.png"
        ok, png = cv2.imencode(".png", cv2.cvtColor(fr.image, cv2.COLOR_RGB2BGR))
        if not ok:
            raise OSError(f"could not encode {out / name}")
        write_atomic(out / name, png.tobytes())
        frames.append({"file": name, **fr.to_dict()})
        if progress is not None:
            progress(k + 1, n)
    truth = {"camera": cam.to_dict(), "surface": asdict(surf), "options": asdict(ren.options),
             "looks": [asdict(lk) for lk in lks], "frames": frames}
    path = out / "truth.json"
    write_atomic(path, json.dumps(truth, indent=1))
    return path


__all__ = ["render_samples"]
