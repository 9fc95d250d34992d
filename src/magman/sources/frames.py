"""Frame sources: a frame grabber, the detector and the calibration, in their own process.

:class:`FrameMeasurer` turns one RGB frame into ball positions in metres: the
scenario's detector built as the closed loop's sensor builds it
(:func:`magman.vision.pipeline.detector_for_paints` on the paints of
:func:`magman.vision.render.default_looks`) and then the calibration -- a full camera model
(:func:`magman.vision.correction.pixel_to_world`, exact on the curved surface)
or, failing that, the homography of the ball-centre plane (the thesis's
pipeline).  Without a calibration file the twin's overhead camera
(:meth:`PinholeCamera.overhead`) is assumed.

The grabbers (the URLs of :mod:`magman.sources`) read through OpenCV ``VideoCapture``,
except GenICam (``harvesters``, an optional extra); ``video://...?realtime=0`` reads a
file as fast as it can.  A grabber that cannot tell when its frame was exposed is
stamped ``capture = grab time - latency_s``.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from magman.measurement import Measurement
from magman.sources.background import ThreadedSource

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


class FrameMeasurer:
    """Detector (one Detection per ball) + ``to_world`` ((N, 2) pixels -> platform x, y
    [m]): RGB frame -> (B, 2) positions [m] (NaN: not found)."""

    def __init__(self, detector: Any, to_world: Callable[[np.ndarray], np.ndarray]) -> None:
        self.detector = detector
        self.to_world = to_world
        self.processing_s: list[float] = []

    @classmethod
    def for_scenario(cls, scenario: Any, calibration: str | None = None) -> FrameMeasurer:
        """The scenario's detector and the calibration file (or the twin's overhead camera)."""
        from magman.surface import Bowl
        from magman.vision.calibration import load_calibration
        from magman.vision.correction import pixel_to_world
        from magman.vision.pinhole import PinholeCamera
        from magman.vision.pipeline import detector_for_paints
        from magman.vision.render import default_looks

        p = scenario.platform
        n = scenario.initial.n_balls
        rb = p.ball.radius_m
        camera, hom = PinholeCamera.overhead(), None
        if calibration:
            cal = load_calibration(calibration)
            camera, hom = cal.camera, cal.homography
        looks = default_looks(n, rb)
        surface = Bowl(p.surface).centre(rb)
        if camera is not None:
            r_px = float(camera.silhouette(np.array([[0.0, 0.0, rb]]), rb).mean_radius_px[0])

            def to_world(px: np.ndarray) -> np.ndarray:
                return pixel_to_world(camera, px, surface, rb)[:, :2]
        else:
            # A homography alone: the ball's apparent radius from the plane's scale.
            h = hom.matrix
            scale = np.sqrt(abs(np.linalg.det(h[:2, :2])))  # m per px, near the centre
            r_px = rb / scale

            def to_world(px: np.ndarray) -> np.ndarray:
                return hom.apply(px)
        kind = getattr(scenario.sensor, "detector", "projection")
        return cls(detector_for_paints(kind, [lk.rgb for lk in looks], r_px), to_world)

    def warm_up(self, shape: tuple[int, int, int] = (480, 640, 3)) -> None:
        """Compile the detector's kernels on a blank frame (not counted as processing)."""
        self.measure(np.zeros(shape, np.uint8))
        self.processing_s.clear()
        if hasattr(self.detector, "reset"):
            self.detector.reset()

    def measure(self, image: np.ndarray) -> np.ndarray:
        """(B, 2) positions [m] of one RGB frame."""
        t0 = time.perf_counter()
        dets = self.detector.detect(image)
        px = np.array([d.centre_px if d.found else (np.nan, np.nan) for d in dets], dtype=float)
        out = np.full((len(dets), 2), np.nan)
        ok = np.all(np.isfinite(px), axis=1)
        if np.any(ok):
            out[ok] = self.to_world(px[ok])
        if len(self.processing_s) < 1_000_000:
            self.processing_s.append(time.perf_counter() - t0)
        return out


class GrabberSource(ThreadedSource):
    """Frames from a grabber callable, measured by a :class:`FrameMeasurer`.

    Parameters
    ----------
    open_grabber : callable
        Returns (grab, release): ``grab() -> RGB ndarray or None`` (None: end
        of stream), ``release()``; raises ValueError when the device is missing.
    latency_s : float
        Grab time minus capture time [s].
    period_s : float or None
        Pace the frames at this period (files and folders); None: as they come.
    """

    def __init__(self, url: str, open_grabber: Callable[[], tuple[Callable, Callable]],
                 measurer: FrameMeasurer, latency_s: float,
                 clock: Callable[[], float] = time.monotonic,
                 period_s: float | None = None) -> None:
        super().__init__(url, clock)
        self._open_grabber = open_grabber
        self.measurer = measurer
        self.latency_s = float(latency_s)
        self.period_s = period_s
        self._grab: Callable | None = None
        self._rel: Callable | None = None
        self._k = 0
        self._next: float | None = None
        self.ended = False

    def _open(self) -> None:
        self._grab, self._rel = self._open_grabber()

    def _read(self) -> Measurement | None:
        if self.ended:
            time.sleep(0.05)
            return None
        if self.period_s is not None:
            now = self.clock()
            self._next = now if self._next is None else self._next + self.period_s
            if self._next > now:
                time.sleep(self._next - now)
            elif now - self._next > self.period_s:  # late by a frame: drop the schedule
                self._next = now
        img = self._grab()
        if img is None:
            self.ended = True
            return None
        t_grab = self.clock()
        pos = self.measurer.measure(img)
        m = Measurement(capture_s=t_grab - self.latency_s, delivery_s=self.clock(),
                        positions_m=pos, source=self.url, frame_id=self._k)
        self._k += 1
        return m

    def _release(self) -> None:
        if self._rel is not None:
            self._rel()


def opencv_grabber(target: Any, what: str, api: int | None = None
                   ) -> Callable[[], tuple[Callable, Callable]]:
    """An opener of ``cv2.VideoCapture(target)`` returning RGB frames."""
    def open_() -> tuple[Callable, Callable]:
        import cv2

        with contextlib.suppress(AttributeError):  # the error below says it in one line
            cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
        cap = cv2.VideoCapture(target) if api is None else cv2.VideoCapture(target, api)
        if not cap.isOpened():
            raise ValueError(f"source {what}: cannot open it with OpenCV")

        def grab() -> np.ndarray | None:
            ok, frame = cap.read()
            if not ok:
                return None
            return cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
        return grab, cap.release
    return open_


def folder_grabber(path: Path, what: str) -> Callable[[], tuple[Callable, Callable]]:
    """An opener of the images in ``path`` (name order), RGB."""
    def open_() -> tuple[Callable, Callable]:
        import cv2

        if not path.is_dir():
            raise ValueError(f"source {what}: {str(path)!r} is not a folder")
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise ValueError(f"source {what}: no images ({', '.join(IMAGE_SUFFIXES)}) in "
                             f"{str(path)!r}")
        it = iter(files)

        def grab() -> np.ndarray | None:
            f = next(it, None)
            if f is None:
                return None
            img = cv2.imread(str(f), cv2.IMREAD_COLOR)
            return None if img is None else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        return grab, lambda: None
    return open_


def opencv_has_gstreamer() -> bool:
    """Whether this OpenCV build can open GStreamer pipelines."""
    import re

    import cv2

    return re.search(r"GStreamer:\s+YES", cv2.getBuildInformation()) is not None


def video_fps(path: str) -> float:
    """Frame rate a video file declares (45 if it declares none)."""
    import cv2

    cap = cv2.VideoCapture(path)
    fps = cap.get(cv2.CAP_PROP_FPS) if cap.isOpened() else 0.0
    cap.release()
    return float(fps) if fps and fps > 0 else 45.0


def genicam_grabber(producer: str, what: str, serial: str | None = None
                    ) -> Callable[[], tuple[Callable, Callable]]:
    """An opener of a GenICam camera through ``harvesters`` (optional extra)."""
    def open_() -> tuple[Callable, Callable]:
        try:
            from harvesters.core import Harvester
        except ImportError:
            raise ValueError(f"source {what}: needs the optional extra "
                             "'genicam' (pip install 'magman[genicam]')") from None
        if not Path(producer).is_file():
            raise ValueError(f"source {what}: no GenTL producer file {producer!r}")
        h = Harvester()
        h.add_file(producer)
        h.update()
        if not h.device_info_list:
            h.reset()
            raise ValueError(f"source {what}: no camera found by {producer!r}")
        ia = h.create({"serial_number": serial} if serial else 0)
        ia.start()

        def grab() -> np.ndarray | None:
            with ia.fetch(timeout=1.0) as buf:
                comp = buf.payload.components[0]
                img = comp.data.reshape(comp.height, comp.width, -1).copy()
            return img if img.shape[2] == 3 else np.repeat(img[:, :, :1], 3, axis=2)

        def release() -> None:
            ia.stop()
            ia.destroy()
            h.reset()
        return grab, release
    return open_
