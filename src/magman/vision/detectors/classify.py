"""Pixel classification by colour lookup table: frame windows and the coarse grid (compiled).

The detectors' innermost loops: every pixel's RGB indexes the lookup table of
a :class:`~magman.vision.colour.ColourClassifier` (``bits`` per channel), and
a pixel is 1 where the table gives the wanted label.  Indices are unsigned
where the frame is read, so numba skips the negative-index test on every
access (a third of the loop); no allocation.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def _touch_rows(img: np.ndarray, ia: int, ib: int, y0: int, x0: int, ja: int, jb: int) -> int:
    # One load per 64-byte line of the window's pixels, all independent: a frame fresh
    # from memory then misses all lines in parallel instead of one row start at a time
    # (the classification pass below is latency-bound otherwise: 30 -> 20 us cold).
    acc = np.uint64(0)
    c0 = np.uint64(0)
    for i in range(np.uint64(ia), np.uint64(ib)):
        y = np.uint64(y0) + i
        for j in range(np.uint64(x0 + ja), np.uint64(x0 + jb), np.uint64(21)):
            acc += np.uint64(img[y, j, c0])
    return acc


@nb.njit(cache=True)
def classify_window(img: np.ndarray, lut: np.ndarray, bits: int, label: int,
                    window: tuple[int, int, int], buf: np.ndarray, pu: np.ndarray,
                    pv: np.ndarray, profiles: bool) -> int:
    """Binary window of one label and, if ``profiles``, its two projections.

    ``window`` = (x0, y0, size).  Pixels of the window [x0, x0+size) x
    [y0, y0+size) that fall outside the frame are 0.  ``buf[i, j]`` = 1 where
    pixel (y0+i, x0+j) has ``label``; ``pu[j]`` sums column j, ``pv[i]`` row i.
    Returns the pixel count.
    """
    x0, y0, size = window
    sh = np.uint64(8 - bits)
    b2 = np.uint64(2 * bits)
    bb = np.uint64(bits)
    c0 = np.uint64(0)
    c1 = np.uint64(1)
    c2 = np.uint64(2)
    lab = np.uint8(label)
    ja = max(0, -x0)
    jb = min(size, img.shape[1] - x0)
    ia = max(0, -y0)
    ib = min(size, img.shape[0] - y0)
    if ja > 0 or jb < size or ia > 0 or ib < size:
        buf[:size, :size] = 0
    pu[:size] = 0.0
    pv[:size] = 0.0
    if jb <= ja or ib <= ia:
        return 0
    if _touch_rows(img, ia, ib, y0, x0, ja, jb) == np.uint64(0xFFFFFFFFFFFFFFFF):
        buf[0, 0] = 0  # never true; keeps the touching loads from being optimised away
    n = 0
    for i in range(ia, ib):
        ui = np.uint64(i)
        y = np.uint64(y0 + i)
        x = np.uint64(x0 + ja)
        row = 0
        for j in range(np.uint64(ja), np.uint64(jb)):
            idx = (((np.uint64(img[y, x, c0]) >> sh) << b2)
                   | ((np.uint64(img[y, x, c1]) >> sh) << bb) | (np.uint64(img[y, x, c2]) >> sh))
            m = np.uint8(1) if lut[idx] == lab else np.uint8(0)
            buf[ui, j] = m
            row += m
            if profiles:
                pu[j] += m
            x += c1
        pv[ui] = row
        n += row
    return n


@nb.njit(cache=True, inline="always")
def _classify_run(img: np.ndarray, lut: np.ndarray, code: tuple, y: np.uint64, x0: int,
                  ui: np.uint64, ja: int, jb: int, buf: np.ndarray) -> int:
    # label pixels ja..jb-1 of window row ui (image row y, window column j at x0 + j);
    # code = (sh, b2, bb, lab): the table index's shifts and the label
    sh, b2, bb, lab = code
    row = 0
    c1 = np.uint64(1)
    x = np.uint64(x0 + ja)
    for j in range(np.uint64(ja), np.uint64(jb)):
        idx = (((np.uint64(img[y, x, np.uint64(0)]) >> sh) << b2)
               | ((np.uint64(img[y, x, c1]) >> sh) << bb)
               | (np.uint64(img[y, x, np.uint64(2)]) >> sh))
        m = np.uint8(1) if lut[idx] == lab else np.uint8(0)
        buf[ui, j] = m
        row += m
        x += c1
    return row


@nb.njit(cache=True)
def classify_annulus(img: np.ndarray, lut: np.ndarray, bits: int, label: int,
                     window: tuple[int, int, int], r_in: float, r_out: float, buf: np.ndarray,
                     rows: np.ndarray) -> int:
    """Like :func:`classify_window`, but only the ring r_in < d <= r_out around the window
    centre is looked at: inside it buf = 1 (assumed ball), outside buf = 0.

    For tracking: a prediction within ``e`` px of the centre puts the outline
    between r - e and r + e.  ``rows`` gets each row's count (assumed pixels
    included).  Returns the count of *looked-at* pixels that have the label.
    """
    x0, y0, size = window
    sh = np.uint64(8 - bits)
    b2 = np.uint64(2 * bits)
    bb = np.uint64(bits)
    lab = np.uint8(label)
    code = (sh, b2, bb, lab)
    half = (size - 1) // 2
    ja = max(0, -x0)
    jb = min(size, img.shape[1] - x0)
    ia = max(0, -y0)
    ib = min(size, img.shape[0] - y0)
    buf[:size, :size] = 0
    rows[:size] = 0.0
    if jb <= ja or ib <= ia:
        return 0
    ri2 = r_in * r_in
    ro2 = r_out * r_out
    n = 0
    for i in range(ia, ib):
        dy2 = float((i - half) * (i - half))
        if dy2 > ro2:
            continue
        ui = np.uint64(i)
        y = np.uint64(y0 + i)
        hw = math.sqrt(ro2 - dy2)
        oa = max(int(math.ceil(half - hw)), ja)
        ob = min(int(math.floor(half + hw)), jb - 1)
        if dy2 < ri2:
            hw = math.sqrt(ri2 - dy2)
            sa = max(int(math.ceil(half - hw)), oa)
            sb = min(int(math.floor(half + hw)), ob)
        else:
            sa = ob + 1
            sb = ob
        row = _classify_run(img, lut, code, y, x0, ui, oa, sa, buf)
        row += _classify_run(img, lut, code, y, x0, ui, max(sb + 1, oa), ob + 1, buf)
        for j in range(np.uint64(sa), np.uint64(sb + 1)):
            buf[ui, j] = 1
        n += row
        rows[ui] = row + max(sb - sa + 1, 0)
    return n


@nb.njit(cache=True)
def coarse_grid_size(height: int, width: int, step: int) -> tuple[int, int]:
    """Rows and columns of the coarse grid: pixels (off + i step, off + j step), off = step // 2."""
    off = step // 2
    return (height - off + step - 1) // step, (width - off + step - 1) // step


@nb.njit(cache=True)
def coarse_labels(img: np.ndarray, lut: np.ndarray, bits: int, step: int, grid: np.ndarray
                  ) -> None:
    """Labels of the coarse grid's pixels (off + i step, off + j step) into ``grid`` (ny, nx)."""
    ny, nx = coarse_grid_size(img.shape[0], img.shape[1], step)
    sh = np.uint64(8 - bits)
    b2 = np.uint64(2 * bits)
    bb = np.uint64(bits)
    c0 = np.uint64(0)
    c1 = np.uint64(1)
    c2 = np.uint64(2)
    st = np.uint64(step)
    off = np.uint64(step // 2)
    for ii in range(np.uint64(ny)):
        i = off + ii * st
        j = off
        for jj in range(np.uint64(nx)):
            grid[ii, jj] = lut[((np.uint64(img[i, j, c0]) >> sh) << b2)
                               | ((np.uint64(img[i, j, c1]) >> sh) << bb)
                               | (np.uint64(img[i, j, c2]) >> sh)]
            j += st
