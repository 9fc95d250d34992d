"""Measurement sources: where the loop's measurements come from, chosen by URL.

=========================================  ===================================================
``twin://HOST:PORT``                       the twin's camera (positions or rendered frames)
``camera://N``                             OpenCV capture device N, detected here
``video:///path/file.mp4``                 a video file, paced at its frame rate
``folder:///path``                         the images of a folder, at ``?fps=`` (45)
``gst://PIPELINE``                         a GStreamer pipeline through OpenCV
``genicam:///path/producer.cti``           a GenICam camera through harvesters (extra)
``raspi-ballpos-shm://3145914``            the lab tracker's SysV shared memory
``raspi-ballpos-http://HOST:5001``         the lab tracker's ``GET /centers``
=========================================  ===================================================

Frame sources and the lab tracker take ``?calibration=FILE`` (from ``magman
vision calibrate``); sources without their own time stamps take
``?latency_s=``; the lab tracker takes ``?balls=N`` (default: the scenario's),
``?poll_hz=`` and ``?stale_s=`` (default 1 s: how long unchanged positions
are trusted when it is not certain the tracker still writes, and failing
reads tolerated, before the stream ends; see :mod:`magman.sources.raspi_ballpos`),
its shared memory ``?format=fff`` (x, y, rotation per ball, the default) or
``?format=ff`` (x, y).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any
from urllib.parse import unquote, urlsplit

from magman.schema import ParameterError
from magman.sources.base import Source

SCHEMES = ("twin", "camera", "video", "folder", "gst", "genicam", "raspi-ballpos-shm",
           "raspi-ballpos-http")
"""Source URL schemes."""

__all__ = ["SCHEMES", "Source", "open_source"]


def _options(url: str, allowed: tuple[str, ...]) -> dict[str, str]:
    from magman.drivers import query_options

    return query_options(url, "source", allowed)


def _number(q: dict[str, str], key: str, default: float, url: str, positive: bool = True
            ) -> float:
    if key not in q:
        return default
    try:
        v = float(q[key])
    except ValueError:
        raise ValueError(f"source {url!r}: {key} must be a number, got {q[key]!r}") from None
    if (positive and not v > 0) or v != v or v < 0:
        raise ValueError(f"source {url!r}: {key} must be {'positive' if positive else '>= 0'}, "
                         f"got {q[key]!r}")
    return v


def open_source(url: str, scenario: Any, clock: Callable[[], float] = time.monotonic) -> Source:
    """The source for ``url`` (not yet configured: use it as a context manager).

    Parameters
    ----------
    url : str
        See the module docstring.
    scenario : Scenario
        Number of balls, ball size, surface, camera latency, detector kind.
    clock : callable
        The loop's clock [s]; measurements are stamped on it.

    Raises
    ------
    ValueError
        Unknown scheme, malformed URL, unknown option.
    """
    from magman.drivers import split_host_port
    from magman.sources.background import ProcessSource

    scheme = url.split("://", 1)[0] if "://" in url else ""
    if scheme not in SCHEMES:
        raise ValueError(f"unknown source URL scheme {scheme or url!r} in {url!r} "
                         f"(use {', '.join(s + '://' for s in SCHEMES)})")
    rest = url.split("://", 1)[1]
    cam = scenario.platform.camera
    default_latency = cam.latency_s - 0.5 * cam.exposure_s
    n_balls = scenario.initial.n_balls

    if scheme == "twin":
        from magman.sources.frames import FrameMeasurer
        from magman.sources.twin import TwinSource

        q = _options(url, ("calibration",))
        host, port = split_host_port(url, "source")
        cal = q.get("calibration")
        inner = TwinSource(host, port, lambda: FrameMeasurer.for_scenario(scenario, cal),
                           clock=clock, url=url)
        return ProcessSource(inner, warm_up=inner.prepare_frames)

    if scheme.startswith("raspi-ballpos"):
        from magman.sources import raspi_ballpos as rb

        shm = scheme == "raspi-ballpos-shm"
        q = _options(url, ("calibration", "balls", "poll_hz", "latency_s", "stale_s",
                           *(("format",) if shm else ())))
        n_f = _number(q, "balls", n_balls, url)
        if not math.isfinite(n_f) or n_f != int(n_f):
            raise ParameterError(f"source {url!r}: balls must be a whole number, "
                                 f"got {q['balls']!r}")
        n = int(n_f)
        if n != n_balls:  # the step takes one position per ball of the scenario
            raise ParameterError(f"source {url!r}: balls={q['balls']} but scenario "
                                 f"{scenario.name!r} has {n_balls} "
                                 f"ball{'s' if n_balls != 1 else ''} (the tracker's first "
                                 f"{n_balls} items are read without ?balls=)")
        poll = _number(q, "poll_hz", 100.0, url)
        lat = _number(q, "latency_s", 0.026, url, positive=False)
        stale = _number(q, "stale_s", rb.DEFAULT_STALE_S, url)
        fmt = rb.check_format(q.get("format", rb.DEFAULT_FORMAT), url)
        to_world = rb.pixel_mapper(q.get("calibration", ""), scenario, url)
        if shm:
            key_s = urlsplit(url).netloc or str(rb.DEFAULT_KEY)
            try:
                key = int(key_s)
            except ValueError:
                raise ValueError(f"source {url!r}: the key must be an integer, "
                                 f"got {key_s!r}") from None
            return rb.ShmSource(key, n, to_world, poll, lat, clock, url=url, fmt=fmt,
                                stale_s=stale)
        host, port = split_host_port(url, "source")
        return rb.HttpSource(host, port, n, to_world, poll, lat, clock, url=url,
                             stale_s=stale)

    from magman.sources import frames as fr

    common = ("calibration", "latency_s")
    if scheme == "camera":
        q = _options(url, common)
        dev = urlsplit(url).netloc
        if not dev.isdigit():
            raise ValueError(f"source {url!r}: expected camera://N (a device number)")
        opener, period = fr.opencv_grabber(int(dev), url), None
    elif scheme == "video":
        q = _options(url, (*common, "realtime"))
        path = unquote(urlsplit(url).path)
        if not Path(path).is_file():
            raise ValueError(f"source {url!r}: no video file {path!r}")
        realtime = q.get("realtime", "1") not in ("0", "false", "no")
        opener = fr.opencv_grabber(path, url)
        period = 1.0 / fr.video_fps(path) if realtime else None
    elif scheme == "folder":
        q = _options(url, (*common, "fps"))
        path = Path(unquote(urlsplit(url).path))
        opener, period = fr.folder_grabber(path, url), 1.0 / _number(q, "fps", cam.rate_hz, url)
    elif scheme == "gst":
        import cv2

        if not fr.opencv_has_gstreamer():
            raise ValueError(f"source {url!r}: this OpenCV is built without GStreamer "
                             "(cv2.getBuildInformation(); install an OpenCV built with it)")
        q = {}
        opener, period = fr.opencv_grabber(unquote(rest), url, cv2.CAP_GSTREAMER), None
    else:  # genicam
        q = _options(url, (*common, "serial"))
        opener = fr.genicam_grabber(unquote(urlsplit(url).path), url, q.get("serial"))
        period = None

    measurer = fr.FrameMeasurer.for_scenario(scenario, q.get("calibration"))
    lat = _number(q, "latency_s", default_latency, url, positive=False)
    return ProcessSource(fr.GrabberSource(url, opener, measurer, lat, clock, period),
                         warm_up=measurer.warm_up)
