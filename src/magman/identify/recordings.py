"""What identification reads: a recording's measurements and the commands applied.

Two kinds of log (docs/identification.md, "What it reads") become one
:class:`Recording`: the project's MCAP recordings, of which only the platform's
geometry is taken (their plant and camera values are what the runtime
*assumed*, kept apart as :attr:`Recording.assumed`, never used as truth), and
CSV position logs without commands (``t_s,x0_m,y0_m[,x1_m,y1_m,...]``, or
``_px`` columns mapped through a calibration file), in which the coils are off.

Every problem is a :class:`RecordingError` naming the file and what is wrong, in
one line.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import re
from pathlib import Path
from typing import Any

import numpy as np

from magman.log_reader import LogError, log_arrays, log_info, log_scenario
from magman.params import CameraParams, ParameterError, PlantParams
from magman.scenario import Scenario, builtin_scenario
from magman.sources.raspi_ballpos import pixel_mapper

__all__ = ["MIN_SAMPLES", "Recording", "RecordingError", "read_csv", "read_mcap",
           "read_recording"]

MIN_SAMPLES = 20
"""Fewest frames with every ball seen that a recording must hold to be identified from."""


class RecordingError(ValueError):
    """A log that cannot be identified from (the message names the file and why)."""


@dataclasses.dataclass(frozen=True)
class Recording:
    """One log as identification sees it (SI units, one clock).

    Attributes
    ----------
    path : str
        The log.
    scenario : Scenario
        The platform's geometry and rates (ball, coils, surface, control rate,
        camera rate and exposure); its plant and camera values are the
        defaults, not the log's.
    assumed : Scenario
        The scenario the log embeds (what its runtime assumed), or the default
        scenario for a CSV log: the "before" of the verification.
    t_s : numpy.ndarray
        (N,) time of each frame [s]: its capture stamp where the log has one,
        else the time it was logged.
    delivery_s : numpy.ndarray or None
        (N,) when each frame reached the loop [s] (MCAP logs only).
    positions_m : numpy.ndarray
        (N, B, 2) ball centres [m]; NaN where a ball was not seen.
    command_t_s : numpy.ndarray
        (n,) command times [s]; empty for a log without commands.
    activations : numpy.ndarray
        (n, K) activations applied from each command on [-], in [0, 1] (zero on
        an all-off tick).
    """

    path: str
    scenario: Scenario
    assumed: Scenario
    t_s: np.ndarray
    delivery_s: np.ndarray | None
    positions_m: np.ndarray
    command_t_s: np.ndarray
    activations: np.ndarray

    @property
    def has_commands(self) -> bool:
        """Whether the log records the commands applied (else: coils off throughout)."""
        return self.command_t_s.size > 0

    @property
    def n_balls(self) -> int:
        """Balls B."""
        return int(self.positions_m.shape[1])

    @property
    def duration_s(self) -> float:
        """Time from the first to the last frame [s]."""
        return float(self.t_s[-1] - self.t_s[0])

    def coil_activity(self) -> float:
        """Mean activation over the log [-] (0: the coils never switched on)."""
        return float(self.activations.mean()) if self.has_commands else 0.0


def geometry(scenario: Scenario) -> Scenario:
    """``scenario`` with the plant and camera values a platform does not tell reset.

    The plant's tilt, coil factor, friction and rolling resistance, and the
    camera's noise, delay and latency take their defaults; gravity, the
    attraction and restitution of balls, and the camera's rate and exposure stay.
    """
    p = scenario.platform
    d, c = PlantParams(), CameraParams()
    plant = dataclasses.replace(
        p.plant, tilt_deg=d.tilt_deg, tilt_azimuth_deg=d.tilt_azimuth_deg,
        coil_coefficient_factor=d.coil_coefficient_factor, friction_b=d.friction_b,
        rolling_resistance=d.rolling_resistance)
    camera = dataclasses.replace(p.camera, noise_std_m=c.noise_std_m,
                                 delay_samples=c.delay_samples, latency_s=c.latency_s)
    return scenario.replace(platform=dataclasses.replace(p, plant=plant, camera=camera))


def _checked(rec: Recording) -> Recording:
    seen = np.isfinite(rec.positions_m).all(axis=(1, 2))
    if rec.t_s.size == 0:
        raise RecordingError(f"LOG {rec.path!r} holds no camera frames")
    if not seen.any():
        raise RecordingError(f"LOG {rec.path!r}: no ball seen in any of its {rec.t_s.size} "
                             "frame(s)")
    if seen.sum() < MIN_SAMPLES:
        raise RecordingError(f"LOG {rec.path!r}: every ball seen in {int(seen.sum())} frame(s); "
                             f"identification needs at least {MIN_SAMPLES}")
    if not (np.diff(rec.t_s) > 0).all():
        i = int(np.argmin(np.diff(rec.t_s) > 0))
        raise RecordingError(f"LOG {rec.path!r}: frame times do not increase (row {i + 2}: "
                             f"{rec.t_s[i + 1]!r} after {rec.t_s[i]!r})")
    return rec


def read_mcap(path: str | Path) -> Recording:
    """A project recording (.mcap) as a :class:`Recording`.

    Raises
    ------
    RecordingError
        Not a readable recording, cut short (``magman recover`` mends it), no
        frames, no ball seen, or too few frames.
    """
    p = str(path)
    try:
        info = log_info(p)
        if not info.closed:
            raise RecordingError(f"LOG {p!r} was cut short ({info.problem or 'not closed'}; "
                                 f"{info.bytes_read} of {info.bytes_total} bytes readable): "
                                 f"mend it with `magman recover {p}` first")
        assumed, _ = log_scenario(p)
        a = log_arrays(p)
    except LogError as exc:
        raise RecordingError(str(exc)) from None
    pos = np.asarray(a["m_positions_m"], dtype=float)
    if pos.ndim != 3 or pos.shape[0] == 0:
        raise RecordingError(f"LOG {p!r} holds no camera frames")
    cap = np.asarray(a["m_capture_s"], dtype=float)
    dlv = np.asarray(a["m_delivery_s"], dtype=float)
    t = np.where(np.isfinite(cap), cap, dlv)
    u = np.asarray(a["activations"], dtype=float)
    off = np.asarray(a["all_off"], dtype=bool)
    u = np.where(off[:, None], 0.0, np.nan_to_num(np.clip(u, 0.0, 1.0)))
    t_cmd = np.asarray(a["t_s"], dtype=float)
    sent = a.get("stamp_sent_s")
    if sent is not None and len(sent) == len(t_cmd) and np.isfinite(sent).all():
        # a runtime's log: the coils take a command when it is sent, a fraction of a
        # millisecond after the tick (on the tick's grid, by the median of that lag)
        t_cmd = t_cmd + float(np.median(sent - t_cmd))
    rec = Recording(path=p, scenario=geometry(assumed), assumed=assumed, t_s=t,
                    delivery_s=dlv, positions_m=pos, command_t_s=t_cmd, activations=u)
    return _checked(_from_release(rec))


def _from_release(rec: Recording) -> Recording:
    """The part of a runtime's log after the ball was let go (its first coil command).

    The twin, like the operator's hand, holds the ball until the first command
    that switches a coil on; the frames before it show a ball at rest that no
    model of a free ball explains.
    """
    on = np.flatnonzero(rec.activations.max(axis=1) > 0) if rec.has_commands else []
    if not len(on):
        return rec
    t0 = rec.command_t_s[on[0]]
    keep = rec.t_s >= t0
    ck = rec.command_t_s >= t0
    return dataclasses.replace(
        rec, t_s=rec.t_s[keep], positions_m=rec.positions_m[keep],
        delivery_s=None if rec.delivery_s is None else rec.delivery_s[keep],
        command_t_s=rec.command_t_s[ck], activations=rec.activations[ck])


_COLUMN = re.compile(r"^([xy])(\d+)_(m|px)$")


def read_csv(path: str | Path, scenario: Scenario | None = None,
             calibration: str | None = None) -> Recording:
    """A position log without commands (CSV, see the module docstring).

    Parameters
    ----------
    path : str or Path
        The CSV file.
    scenario : Scenario, optional
        The platform's geometry (default: the shipped ``natural_oscillation``'s).
    calibration : str, optional
        A calibration file (``magman vision calibrate``), needed for pixel columns.

    Raises
    ------
    RecordingError
        Missing file, bad header, a value that is not a number, pixel columns
        without a calibration, or too few frames.
    """
    p = Path(path)
    if not p.is_file():
        raise RecordingError(f"LOG {str(p)!r} does not exist")
    with open(p, newline="") as f:
        rows = list(csv.reader(f))
    rows = [r for r in rows if r and any(c.strip() for c in r)]
    if not rows:
        raise RecordingError(f"LOG {str(p)!r} is empty")
    head = [c.strip() for c in rows[0]]
    if head[0] != "t_s" or len(head) < 3 or (len(head) - 1) % 2:
        raise RecordingError(f"LOG {str(p)!r}: the header must be t_s,x0_m,y0_m[,x1_m,y1_m,...] "
                             f"(or _px columns), got {','.join(head)!r}")
    units = set()
    for i, name in enumerate(head[1:]):
        m = _COLUMN.match(name)
        want = ("x", "y")[i % 2], str(i // 2)
        if m is None or (m.group(1), m.group(2)) != want:
            raise RecordingError(f"LOG {str(p)!r}: column {i + 2} is {name!r}, expected "
                                 f"{want[0]}{want[1]}_m or {want[0]}{want[1]}_px")
        units.add(m.group(3))
    if len(units) > 1:
        raise RecordingError(f"LOG {str(p)!r}: mixes _m and _px columns")
    data = np.full((len(rows) - 1, len(head)), np.nan)
    for i, r in enumerate(rows[1:]):
        if len(r) != len(head):
            raise RecordingError(f"LOG {str(p)!r}: row {i + 2} has {len(r)} fields, the header "
                                 f"{len(head)} (the file may be cut short)")
        for j, c in enumerate(r):
            c = c.strip()
            try:
                data[i, j] = float(c) if c else math.nan
            except ValueError:
                raise RecordingError(f"LOG {str(p)!r}: row {i + 2}, column {head[j]!r}: "
                                     f"{c!r} is not a number") from None
    if data.shape[0] == 0 or not np.isfinite(data[:, 0]).all():
        raise RecordingError(f"LOG {str(p)!r}: "
                             + ("no rows" if data.shape[0] == 0 else "a row without t_s"))
    base = scenario if scenario is not None else builtin_scenario("natural_oscillation")
    xy = data[:, 1:].reshape(len(data), -1, 2)
    if units == {"px"}:
        xy = _to_metres(xy, base, calibration, str(p))
    seen = np.isfinite(xy).all(axis=(1, 2))
    if seen.any():  # the scenario's balls where the log first sees them
        first = xy[np.argmax(seen)]
        try:
            base = base.replace(initial=dataclasses.replace(
                base.initial, positions_m=tuple((float(x), float(y)) for x, y in first),
                velocities_m_s=(), spin_rad_s=()))
        except ParameterError as exc:
            raise RecordingError(f"LOG {str(p)!r}: its first frame does not fit the "
                                 f"platform ({exc})") from None
    rec = Recording(path=str(p), scenario=geometry(base), assumed=base, t_s=data[:, 0],
                    delivery_s=None, positions_m=xy, command_t_s=np.zeros(0),
                    activations=np.zeros((0, base.platform.coils.n_coils)))
    return _checked(rec)


def _to_metres(px: np.ndarray, scenario: Scenario, calibration: str | None,
               where: str) -> np.ndarray:
    if not calibration:
        raise RecordingError(f"LOG {where!r} has pixel columns: give --calibration FILE "
                             "(a calibration from magman vision calibrate)")
    try:
        to_world = pixel_mapper(calibration, scenario, "--calibration")
    except (ParameterError, ValueError, OSError) as exc:
        raise RecordingError(f"--calibration {calibration!r}: {exc}") from None
    flat = px.reshape(-1, 2)
    out = np.full_like(flat, np.nan)
    ok = np.isfinite(flat).all(axis=1)
    out[ok] = to_world(flat[ok])
    return out.reshape(px.shape)


def read_recording(path: str | Path, scenario: Scenario | None = None,
                   calibration: str | None = None) -> Recording:
    """An MCAP recording or a CSV position log, by its suffix (see the module docstring)."""
    suffix = Path(path).suffix.lower()
    if suffix == ".mcap":
        return read_mcap(path)
    if suffix == ".csv":
        return read_csv(path, scenario, calibration)
    raise RecordingError(f"LOG {str(path)!r}: expected a .mcap recording or a .csv position log")


def describe(rec: Recording) -> dict[str, Any]:
    """A recording's summary for reports."""
    seen = np.isfinite(rec.positions_m).all(axis=(1, 2))
    return {"path": rec.path, "frames": int(rec.t_s.size), "frames_seen": int(seen.sum()),
            "duration_s": rec.duration_s, "balls": rec.n_balls,
            "commands": int(rec.command_t_s.size), "mean_activation": rec.coil_activity()}
