"""Frame sources for offline vision: image files, image folders, video files and cameras.

Frames are (H, W, 3) uint8 RGB, as everything in :mod:`magman.vision` expects.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from magman.params import ParameterError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm")
"""File suffixes read as images (lower case)."""


def image_files(folder: str | Path) -> list[Path]:
    """The image files of a folder, sorted by name; raise if it holds none."""
    path = Path(folder)
    if not path.is_dir():
        raise ParameterError(f"{folder}: not a folder")
    files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not files:
        raise ParameterError(f"{folder}: no images ({', '.join(IMAGE_SUFFIXES)})")
    return files


def read_image(path: str | Path) -> np.ndarray:
    """An image file as (H, W, 3) uint8 RGB."""
    import cv2

    im = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if im is None:
        raise ParameterError(f"{path}: not a readable image")
    return np.ascontiguousarray(cv2.cvtColor(im, cv2.COLOR_BGR2RGB))


def load_folder(folder: str | Path) -> tuple[list[str], list[np.ndarray]]:
    """(file names, RGB frames) of every image in a folder."""
    files = image_files(folder)
    return [f.name for f in files], [read_image(f) for f in files]


def frame_count(source: str, max_frames: int | None = None) -> int | None:
    """How many frames :func:`iter_frames` will yield, if known (image folders and files)."""
    path = Path(source)
    if path.is_dir():
        n = len(image_files(path))
    elif path.is_file() and path.suffix.lower() in IMAGE_SUFFIXES:
        n = 1
    else:
        return None  # a video's frame count in its header is not reliable; a camera has none
    return n if max_frames is None else min(n, max_frames)


def iter_frames(source: str, max_frames: int | None = None) -> Iterator[tuple[str, np.ndarray]]:
    """(name, RGB frame) from a video file, an image file or folder, or a camera index.

    Parameters
    ----------
    source : str
        A folder of images, an image or video file, or a camera index (an
        integer, for ``cv2.VideoCapture``).
    max_frames : int, optional
        Stop after this many frames (>= 1).
    """
    import cv2

    if max_frames is not None and (isinstance(max_frames, bool) or max_frames < 1):
        raise ParameterError(f"--max-frames must be >= 1, got {max_frames}")
    n = 0
    path = Path(source)
    if path.is_dir():
        for f in image_files(path)[:max_frames]:
            yield f.name, read_image(f)
        return
    try:  # OpenCV's own warnings would add lines to the one-line error
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    except AttributeError:  # pragma: no cover - older OpenCV
        pass
    if source.strip().lstrip("-").isdigit() and not path.exists():
        if int(source) < 0:  # OpenCV crashes on some negative indices
            raise ParameterError(f"camera index must be >= 0, got {source}")
        cap = cv2.VideoCapture(int(source))
        what = f"camera {source}"
    elif path.is_file():
        if path.suffix.lower() in IMAGE_SUFFIXES:
            yield path.name, read_image(path)
            return
        cap = cv2.VideoCapture(str(path))
        what = str(path)
    else:
        raise ParameterError(f"{source}: no such file, folder or camera")
    if not cap.isOpened():
        raise ParameterError(f"{what}: cannot open as a video (or not an image file: "
                             f"{', '.join(IMAGE_SUFFIXES)})")
    try:
        while max_frames is None or n < max_frames:
            ok, bgr = cap.read()
            if not ok:
                break
            yield f"{n:06d}", np.ascontiguousarray(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
            n += 1
    finally:
        cap.release()
    if n == 0:
        raise ParameterError(f"{what}: no frames could be read")
