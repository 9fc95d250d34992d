"""Compiled kernels of the renderer: per-pixel shading and compositing, sensor quantisation.

Internal to :mod:`magman.vision.render`.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_F_SHADING, _F_SPECULAR, _F_SPOTS, _F_SHADOW, _F_AA, _F_BAYER = 1, 2, 4, 8, 16, 32


# fastmath without "nnan"/"ninf": NaN depths (rays that miss everything) must compare false.
@nb.njit(cache=True, error_model="numpy", fastmath={"nsz", "arcp", "contract", "afn", "reassoc"})
def _draw(out: np.ndarray, bg: tuple, rays: tuple, regions: tuple, balls: tuple, spot: tuple,
          edges: tuple, light: np.ndarray, prm: np.ndarray, flags: int) -> None:
    """Redraw the pixels of ``boxes`` in ``out``: (H, W, 1) mosaic or (H, W, 3) RGB, in DN.

    Per pixel and ball, coverage and colour are averaged over the ball's ``nks[b]``
    sub-frames; the balls are then composited by depth over the (shadowed)
    background.  For balls that do not overlap in the image this equals the
    average of composited sub-frames.

    The arguments, grouped: ``bg`` = (bg_rgb, bg_pts, bg_nrm, bg_depth), the
    background's colour and ray hits; ``rays`` = (dirs, o), the pixel rays and the
    camera centre; ``regions`` = (boxes, ball_boxes, shadow_boxes), the pixel boxes
    to redraw, of each ball and of each ball's shadow; ``balls`` = (pos, nks,
    pos_mid, radius, albedo), the centres per sub-frame and their count, the
    mid-exposure centres, radii and colours; ``spot`` = (spot_dir, spot_cos,
    spot_n, spot_rgb), the paint spots (see :meth:`Renderer._world_spots`);
    ``edges`` = (ang_px, edge_in, edge_out), the anti-aliasing thresholds;
    ``light`` the unit light direction, ``prm`` the lighting constants, ``flags``
    the effects (``_F_*``).
    """
    bg_rgb, bg_pts, bg_nrm, bg_depth = bg
    dirs, o = rays
    boxes, ball_boxes, shadow_boxes = regions
    pos, nks, pos_mid, radius, albedo = balls
    spot_dir, spot_cos, spot_n, spot_rgb = spot
    ang_px, edge_in, edge_out = edges
    nb_ = pos.shape[0]
    shading = (flags & _F_SHADING) != 0
    specular = (flags & _F_SPECULAR) != 0
    spots = (flags & _F_SPOTS) != 0
    shadow = (flags & _F_SHADOW) != 0
    aa = (flags & _F_AA) != 0
    bayer = (flags & _F_BAYER) != 0
    amb, dif = prm[0], prm[1]
    ks, shin, ks_spot, shin_spot = prm[2], prm[3], prm[4], prm[5]
    ao_k, pen = prm[6], prm[7]
    lx, ly, lz = light[0], light[1], light[2]
    cos_hp, sin_hp = math.cos(0.5 * pen), math.sin(0.5 * pen)
    ox, oy, oz = o[0], o[1], o[2]
    lay_t = np.empty(nb_)
    lay_c = np.empty(nb_)
    lay_rgb = np.empty((nb_, 3))
    col = np.empty(3)
    bgc = np.empty(3)
    for m in range(boxes.shape[0]):
        for i in range(boxes[m, 0], boxes[m, 1]):
            for j in range(boxes[m, 2], boxes[m, 3]):
                dx, dy, dz = dirs[i, j, 0], dirs[i, j, 1], dirs[i, j, 2]
                bgc[0], bgc[1], bgc[2] = bg_rgb[i, j, 0], bg_rgb[i, j, 1], bg_rgb[i, j, 2]
                depth = bg_depth[i, j]
                nl = 0
                for b in range(nb_):
                    if (i < ball_boxes[b, 0] or i >= ball_boxes[b, 1]
                            or j < ball_boxes[b, 2] or j >= ball_boxes[b, 3]):
                        continue
                    r = radius[b]
                    r2 = r * r
                    sum_c = 0.0
                    col[0] = 0.0
                    col[1] = 0.0
                    col[2] = 0.0
                    t_min = math.inf
                    for k in range(nks[b]):
                        px, py, pz = pos[b, k, 0], pos[b, k, 1], pos[b, k, 2]
                        wx, wy, wz = px - ox, py - oy, pz - oz
                        d2 = wx * wx + wy * wy + wz * wz
                        bp = dx * wx + dy * wy + dz * wz
                        if bp <= 0.0:
                            continue
                        perp2 = max(d2 - bp * bp, 0.0)
                        if aa:
                            # sin^2 of the angle to the centre against the cone's
                            # half-angle -+ half a pixel: trigonometry only at the edge.
                            s2 = perp2 / d2
                            if s2 >= edge_out[b, k]:
                                continue
                            if s2 <= edge_in[b, k]:
                                cov = 1.0
                            else:
                                theta = math.atan2(math.sqrt(perp2), bp)
                                alpha = math.asin(min(r / math.sqrt(d2), 1.0))
                                cov = 0.5 + (alpha - theta) / ang_px[b]
                                if cov <= 0.0:
                                    continue
                                if cov > 1.0:
                                    cov = 1.0
                        else:
                            if perp2 >= r2:
                                continue
                            cov = 1.0
                        t = bp - math.sqrt(max(r2 - perp2, 0.0))
                        if depth < t:
                            continue  # the bowl is in front of the ball
                        t_min = min(t_min, t)
                        hx = ox + t * dx - px
                        hy = oy + t * dy - py
                        hz = oz + t * dz - pz
                        hn = math.sqrt(hx * hx + hy * hy + hz * hz)
                        hx /= hn
                        hy /= hn
                        hz /= hn
                        is_spot = False
                        if spots:
                            # Spot centres already turned to the world frame for this
                            # sub-frame (R s), visible ones first.
                            for s in range(spot_n[b, k]):
                                if (hx * spot_dir[b, k, s, 0] + hy * spot_dir[b, k, s, 1]
                                        + hz * spot_dir[b, k, s, 2]) > spot_cos[b, k, s]:
                                    is_spot = True
                                    break
                        cnl = hx * lx + hy * ly + hz * lz
                        lam = amb + dif * max(cnl, 0.0) if shading else 1.0
                        sp = 0.0
                        if specular and shading and cnl > 0.0:
                            ex, ey, ez = lx - dx, ly - dy, lz - dz
                            nh = (hx * ex + hy * ey + hz * ez) / math.sqrt(ex * ex + ey * ey
                                                                           + ez * ez)
                            if nh > 0.8:  # 0.8^25 = 4e-3: no visible highlight below
                                sp = ks_spot * nh ** shin_spot if is_spot else ks * nh ** shin
                        for c in range(3):
                            base = spot_rgb[b, c] if is_spot else albedo[b, c]
                            col[c] += cov * (base * lam + sp)
                        sum_c += cov
                    if sum_c <= 0.0:
                        continue
                    # Insert (depth, mean coverage, premultiplied colour), sorted by depth.
                    p_l = nl
                    while p_l > 0 and lay_t[p_l - 1] > t_min:
                        lay_t[p_l] = lay_t[p_l - 1]
                        lay_c[p_l] = lay_c[p_l - 1]
                        for c in range(3):
                            lay_rgb[p_l, c] = lay_rgb[p_l - 1, c]
                        p_l -= 1
                    inv_k = 1.0 / nks[b]
                    lay_t[p_l] = t_min
                    lay_c[p_l] = sum_c * inv_k
                    for c in range(3):
                        lay_rgb[p_l, c] = col[c] * inv_k
                    nl += 1
                trans_all = 1.0
                for L in range(nl):
                    trans_all *= 1.0 - lay_c[L]
                touched = False
                if shadow and depth == depth and trans_all > 1e-6:
                    sx, sy, sz = bg_pts[i, j, 0], bg_pts[i, j, 1], bg_pts[i, j, 2]
                    nx, ny, nz = bg_nrm[i, j, 0], bg_nrm[i, j, 1], bg_nrm[i, j, 2]
                    amb_f = 1.0
                    vis = 1.0
                    for b in range(nb_):
                        if (i < shadow_boxes[b, 0] or i >= shadow_boxes[b, 1]
                                or j < shadow_boxes[b, 2] or j >= shadow_boxes[b, 3]):
                            continue
                        wx = pos_mid[b, 0] - sx
                        wy = pos_mid[b, 1] - sy
                        wz = pos_mid[b, 2] - sz
                        dist = math.sqrt(wx * wx + wy * wy + wz * wz)
                        r = radius[b]
                        if dist <= r:
                            continue
                        sa = r / dist
                        cphi = (nx * wx + ny * wy + nz * wz) / dist
                        if cphi > 0.0 and sa > 0.5:
                            # Sphere's ambient occlusion cos(phi) (r/d)^2, cut at d = 2 r
                            # and rescaled so that it is 1 at the contact point.
                            amb_f *= 1.0 - ao_k * cphi * (sa * sa - 0.25) * (4.0 / 3.0)
                        # Direct light: the angle beta between the light and the ball's
                        # centre against the ball's angular radius asin(r/d), over a
                        # penumbra of width pen: visibility 0.5 + (beta - asin(r/d))/pen,
                        # with sin(beta - a) for beta - a (|beta - a| <= pen/2 is small).
                        cb = (lx * wx + ly * wy + lz * wz) / dist
                        ca = math.sqrt(1.0 - sa * sa)
                        if cb > ca * cos_hp - sa * sin_hp:
                            sb = math.sqrt(max(1.0 - cb * cb, 0.0))
                            v = 0.5 + (sb * ca - cb * sa) / pen
                            vis *= min(max(v, 0.0), 1.0)
                    if amb_f < 1.0 or vis < 1.0:
                        cnl = max(nx * lx + ny * ly + nz * lz, 0.0)
                        fac = (amb * amb_f + dif * cnl * vis) / (amb + dif * cnl)
                        bgc[0] *= fac
                        bgc[1] *= fac
                        bgc[2] *= fac
                        touched = True
                if nl == 0 and not touched:
                    continue
                trans = 1.0
                for c in range(3):
                    col[c] = 0.0
                for L in range(nl):
                    for c in range(3):
                        col[c] += trans * lay_rgb[L, c]
                    trans *= 1.0 - lay_c[L]
                for c in range(3):
                    col[c] += trans * bgc[c]
                if bayer:
                    out[i, j, 0] = col[(i & 1) + (j & 1)]  # RGGB: R (0,0), G, G, B (1,1)
                else:
                    for c in range(3):
                        out[i, j, c] = col[c]


@nb.njit(cache=True)
def _quantise(src: np.ndarray, bits: np.ndarray, table: np.ndarray, std: float,
              dst: np.ndarray) -> None:
    """dst = clip(round(src + std * N(0, 1)), 0, 255); four 16-bit normal quantiles per word."""
    mask = np.uint64(0xFFFF)
    for i in range(src.size):
        v = src[i]
        if std > 0.0:
            word = bits[i >> 2]
            idx = (word >> np.uint64(16 * (i & 3))) & mask
            v += std * table[np.int64(idx)]
        q = math.floor(v + 0.5)
        if q < 0.0:
            q = 0.0
        elif q > 255.0:
            q = 255.0
        dst[i] = np.uint8(q)


_NORMAL_TABLE: np.ndarray | None = None


def _normal_table() -> np.ndarray:
    # Quantiles of N(0, 1) at (k + 1/2) / 2^16: an exact normal to 16-bit resolution,
    # tails to +-4.3 sigma; a 16-bit index costs a quarter of one random word.
    global _NORMAL_TABLE
    if _NORMAL_TABLE is None:
        from scipy.special import ndtri
        _NORMAL_TABLE = ndtri((np.arange(65536) + 0.5) / 65536.0).astype(np.float32)
    return _NORMAL_TABLE


def _bayer_code() -> int:
    import cv2
    # OpenCV 5 names the pattern by its first 2x2 block; older versions by the
    # second row ("BG" meant RGGB).
    return int(getattr(cv2, "COLOR_BayerRGGB2RGB", cv2.COLOR_BayerBG2RGB))



def _mosaic(rgb: np.ndarray) -> np.ndarray:
    """RGGB mosaic (H, W) of an RGB image (H, W, 3): R at (0, 0), B at (1, 1)."""
    raw = np.empty(rgb.shape[:2], dtype=rgb.dtype)
    raw[0::2, 0::2] = rgb[0::2, 0::2, 0]
    raw[0::2, 1::2] = rgb[0::2, 1::2, 1]
    raw[1::2, 0::2] = rgb[1::2, 0::2, 1]
    raw[1::2, 1::2] = rgb[1::2, 1::2, 2]
    return raw


