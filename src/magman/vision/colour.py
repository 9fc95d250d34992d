"""Pixel colour classes from HSV rules, precomputed into an RGB lookup table.

As the lab's tracker (and the thesis's, Sec 4.1): a ball colour is a hue +-
tolerance with a minimum saturation and value.  Converting every frame to HSV
costs more than the whole detection, so the rule is evaluated *once* per RGB
colour into a table ``rgb -> label``, one look-up per pixel.

A full 256^3 table is 16 MiB; with ``bits`` < 8 it keeps the top ``bits`` of
each channel (6 bits: 256 KiB, L2-resident), and each bin gets the label of
its centre colour (``fill="centre"``, fast to build) or of most of its colours
(``fill="majority"``, least error for uniform colours).
:meth:`ColourClassifier.table_error` and :meth:`~ColourClassifier.pixel_error`
measure what the quantisation costs against the exact rule.

HSV convention (as OpenCV's ``COLOR_RGB2HSV_FULL`` on float input): V = max(R,
G, B) / 255, S = (max - min) / max, hue in degrees [0, 360) with red at 0,
green at 120 and blue at 240.  Label 0 is the background; rule k gives label
k + 1.  When several rules accept a colour, the one with the nearest hue wins.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numba as nb
import numpy as np

from magman.params import ParameterError, check_range

MAX_CLASSES = 254
"""Labels are uint8 and 255 is kept free, so at most 254 colour classes."""


@dataclass(frozen=True)
class HueRule:
    """One colour class: hue within a tolerance, enough saturation and brightness.

    Attributes
    ----------
    name : str
        Name of the class (e.g. the ball's colour).
    hue_deg : float
        Centre hue [deg], in [0, 360).
    hue_tol_deg : float
        Half-width of the accepted hue interval [deg], in (0, 180].
    s_min : float
        Minimum saturation (max - min) / max [-], in [0, 1].  Rejects the white
        background and the white specular highlights.
    v_min : float
        Minimum value max(R, G, B) / 255 [-], in [0, 1].  Rejects shadows and
        dark noise, whose hue is meaningless.
    """

    name: str
    hue_deg: float
    hue_tol_deg: float = 20.0
    s_min: float = 0.35
    v_min: float = 0.15

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ParameterError(f"colour rule name must be a non-empty string, got {self.name!r}")
        check_range(f"colour {self.name}.hue_deg", self.hue_deg, 0.0, 360.0)
        check_range(f"colour {self.name}.hue_tol_deg", self.hue_tol_deg, 1e-9, 180.0)
        check_range(f"colour {self.name}.s_min", self.s_min, 0.0, 1.0)
        check_range(f"colour {self.name}.v_min", self.v_min, 0.0, 1.0)

    @classmethod
    def from_rgb(cls, name: str, rgb: Sequence[int], hue_tol_deg: float = 25.0,
                 s_min: float | None = None, v_min: float | None = None) -> HueRule:
        """A rule centred on the hue of a colour.

        Parameters
        ----------
        rgb : sequence of 3 ints
            The colour (0-255 per channel), e.g. a ball's paint.
        hue_tol_deg : float
            Hue half-width [deg].
        s_min, v_min : float, optional
            Thresholds [-]; by default 3/4 of the colour's own saturation and a
            third of its value.  Shading scales a colour and keeps its
            saturation, while the outline's mixed pixels and the highlight lose
            it, so a high s_min keeps the shaded limb and cuts the outline where
            the pixel is mostly paint, all round the ball: on rendered frames
            this halves the error of s_min = S / 2 for some colours.
        """
        r, g, b = (check_range(f"colour {name} rgb", c, 0, 255) for c in rgb)
        h, s, v = _hsv_scalar(r, g, b)
        if s <= 0.0:
            raise ParameterError(f"colour {name} rgb={tuple(rgb)} is grey: it has no hue")
        return cls(name, h % 360.0, hue_tol_deg,
                   0.75 * s if s_min is None else s_min,
                   v / 3.0 if v_min is None else v_min)

    def to_dict(self) -> dict[str, float | str]:
        """The rule as a JSON-ready dict."""
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> HueRule:
        """Inverse of :meth:`to_dict`."""
        return cls(str(d["name"]), float(d["hue_deg"]), float(d["hue_tol_deg"]),
                   float(d["s_min"]), float(d["v_min"]))

    def replace(self, **changes: float) -> HueRule:
        """A copy with some thresholds changed."""
        d = self.to_dict()
        d.update(changes)
        return HueRule.from_dict(d)


PAINTS: dict[str, tuple[int, int, int]] = {
    "red": (200, 35, 35), "blue": (30, 60, 190), "green": (40, 160, 60),
    "yellow": (215, 190, 40), "magenta": (180, 40, 160), "orange": (230, 110, 30),
    "cyan": (40, 170, 190), "purple": (110, 50, 170),
}
"""Reference paints of the balls [DN at full illumination]: what :data:`PRESETS` derive from
(and what :mod:`magman.vision.render` paints with)."""

EXPOSURE_RANGE = (0.3, 1.8)
"""Scale of a paint's DN the presets must survive: 0.3 (a dim frame, a shaded limb) to 1.8
(an over-exposed frame: the brightest channel clips at 255 while the others keep growing, which
turns the hue -- orange (230, 110, 30) reaches 43 deg at 1.8 x; an independent renderer showed
its orange at a median of 41 deg)."""

WHITE_BALANCE = 0.15
"""Relative error of the red and of the blue channel gain against green that the presets must
survive (a white balance off by +-15 %, warm or cool light)."""

PAINT_MARGIN_DEG = 8.0
"""Hue margin beyond the computed spread [deg]: paint batches differ from the reference paints,
and demosaicing and noise scatter the hue of single pixels."""

MIN_TOLERANCE_DEG = 20.0
"""Smallest preset half-width [deg] (the classic hue +- 20 deg rule)."""


def hue_spread(rgb: Sequence[int], exposure: tuple[float, float] = EXPOSURE_RANGE,
               white_balance: float = WHITE_BALANCE, n: int = 61) -> tuple[float, float, float]:
    """Hue span of a paint under exposure and white-balance changes.

    The paint's DN are scaled by k in ``exposure`` and the red and blue gains
    by 1 +- ``white_balance``, then clipped to 0-255, as a sensor does (added
    white keeps the hue until a channel clips: clipping and the light's colour
    are what turn it).

    Returns
    -------
    (centre, half_width, min_saturation) : hue [deg] of the span's middle, half its width
    [deg], and the lowest saturation met [-].
    """
    c = np.asarray([float(x) for x in rgb])
    k = np.linspace(exposure[0], exposure[1], n)
    g = np.linspace(1.0 - white_balance, 1.0 + white_balance, 7)
    kk, gr, gb = np.meshgrid(k, g, g, indexing="ij")
    cols = np.clip(np.stack([kk * gr * c[0], kk * c[1], kk * gb * c[2]], axis=-1), 0, 255)
    mx, mn = cols.max(axis=-1), cols.min(axis=-1)
    d = mx - mn
    if np.any(d <= 0):
        raise ParameterError(f"paint {tuple(rgb)} turns grey within the exposure range")
    r_, g_, b_ = cols[..., 0], cols[..., 1], cols[..., 2]
    h = np.where(mx == r_, 60.0 * (g_ - b_) / d,
                 np.where(mx == g_, 120.0 + 60.0 * (b_ - r_) / d, 240.0 + 60.0 * (r_ - g_) / d))
    h0 = _hsv_scalar(c[0], c[1], c[2])[0]
    rel = (h - h0 + 180.0) % 360.0 - 180.0  # unwrapped around the paint's own hue
    lo, hi = float(rel.min()), float(rel.max())
    return (h0 + 0.5 * (lo + hi)) % 360.0, 0.5 * (hi - lo), float((d / mx).min())


def derive_preset(name: str, rgb: Sequence[int], margin_deg: float = PAINT_MARGIN_DEG,
                  min_tol_deg: float = MIN_TOLERANCE_DEG) -> HueRule:
    """The preset of a paint: its hue spread (:func:`hue_spread`) plus a margin.

    Centre hue: the middle of the spread; half-width: half the spread plus
    ``margin_deg``, at least ``min_tol_deg``; s_min: 0.5 (every paint keeps
    S >= 0.65 over the spread, while the white print, the highlights and the
    outline's mixed pixels fall below); v_min 0.15 (shadows and dark noise).
    Neighbouring presets may overlap: a classifier gives a colour to the
    nearest centre hue among the rules that accept it.
    """
    centre, half, _ = hue_spread(rgb)
    return HueRule(name, round(centre, 1), round(max(half + margin_deg, min_tol_deg), 1),
                   0.5, 0.15)


PRESETS: dict[str, HueRule] = {
    "red": HueRule("red", 359.9, 20.0, 0.5, 0.15),
    "blue": HueRule("blue", 226.9, 20.0, 0.5, 0.15),
    "green": HueRule("green", 131.1, 20.0, 0.5, 0.15),
    "yellow": HueRule("yellow", 53.0, 20.0, 0.5, 0.15),
    "magenta": HueRule("magenta", 306.3, 27.2, 0.5, 0.15),
    "orange": HueRule("orange", 31.7, 20.0, 0.5, 0.15),
    "cyan": HueRule("cyan", 186.4, 20.0, 0.5, 0.15),
    "purple": HueRule("purple", 274.0, 24.1, 0.5, 0.15),
}
"""Named rules for the reference paints on a white background: ``derive_preset(name,
PAINTS[name])`` (a test checks that they agree); written out so that importing costs nothing."""


def parse_rule(spec: str) -> HueRule:
    """A rule from a command-line word.

    ``"blue"`` (a preset) or ``"name:hue[:tol[:s_min[:v_min]]]"`` with hue and
    tolerance in degrees, e.g. ``"ball:225:18:0.4:0.2"``.
    """
    parts = spec.split(":")
    if len(parts) == 1:
        if spec not in PRESETS:
            raise ParameterError(f"unknown colour {spec!r}; presets are {sorted(PRESETS)} or "
                                 "use name:hue[:tol[:s_min[:v_min]]]")
        return PRESETS[spec]
    try:
        nums = [float(p) for p in parts[1:]]
    except ValueError:
        raise ParameterError(f"colour {spec!r}: expected name:hue[:tol[:s_min[:v_min]]] with "
                             "numbers") from None
    if len(nums) > 4:
        raise ParameterError(f"colour {spec!r}: too many fields")
    keys = ("hue_deg", "hue_tol_deg", "s_min", "v_min")
    base = PRESETS.get(parts[0], HueRule(parts[0], nums[0]))
    return base.replace(name=parts[0], **dict(zip(keys, nums, strict=False)))


# --- compiled kernels --------------------------------------------------------------------------

@nb.njit(cache=True, inline="always")
def _hsv_scalar(r: float, g: float, b: float) -> tuple[float, float, float]:
    mx = max(r, g, b)
    mn = min(r, g, b)
    v = mx / 255.0
    if mx <= 0.0:
        return 0.0, 0.0, 0.0
    d = mx - mn
    s = d / mx
    if d <= 0.0:
        return 0.0, s, v
    if mx == r:
        h = 60.0 * (g - b) / d
    elif mx == g:
        h = 120.0 + 60.0 * (b - r) / d
    else:
        h = 240.0 + 60.0 * (r - g) / d
    if h < 0.0:
        h += 360.0
    return h, s, v


@nb.njit(cache=True, inline="always")
def _label_exact(r: float, g: float, b: float, rules: np.ndarray) -> int:
    # rules: (K, 4) rows (hue, tol, s_min, v_min).  Nearest accepting hue wins.
    h, s, v = _hsv_scalar(r, g, b)
    best = 0
    best_d = 1e9
    for k in range(rules.shape[0]):
        if s < rules[k, 2] or v < rules[k, 3] or s <= 0.0:
            continue
        d = abs(h - rules[k, 0]) % 360.0
        if d > 180.0:
            d = 360.0 - d
        if d <= rules[k, 1] and d < best_d:
            best_d = d
            best = k + 1
    return best


@nb.njit(cache=True)
def _rgb_to_hsv_many(rgb: np.ndarray, out: np.ndarray) -> None:
    for i in range(rgb.shape[0]):
        h, s, v = _hsv_scalar(float(rgb[i, 0]), float(rgb[i, 1]), float(rgb[i, 2]))
        out[i, 0] = h
        out[i, 1] = s
        out[i, 2] = v


@nb.njit(cache=True)
def _build_centre(rules: np.ndarray, bits: int, lut: np.ndarray) -> None:
    n = 1 << bits
    w = float(1 << (8 - bits))
    half = 0.5 * (w - 1.0)
    for i in range(n):
        r = i * w + half
        for j in range(n):
            g = j * w + half
            base = (i * n + j) * n
            for k in range(n):
                lut[base + k] = _label_exact(r, g, k * w + half, rules)


@nb.njit(cache=True)
def _coarse_from_fine(fine: np.ndarray, bits: int, coarse_bits: int, n_labels: int,
                      lut: np.ndarray) -> None:
    # majority over the fine bins inside each coarse bin (of the 8-bit table: its colours)
    n = 1 << coarse_bits
    nf = 1 << bits
    w = 1 << (bits - coarse_bits)
    votes = np.zeros(n_labels + 1, np.int64)
    for i in range(n):
        for j in range(n):
            for k in range(n):
                votes[:] = 0
                for a in range(w):
                    for b in range(w):
                        base = ((i * w + a) * nf + (j * w + b)) * nf + k * w
                        for c in range(w):
                            votes[fine[base + c]] += 1
                lut[(i * n + j) * n + k] = np.argmax(votes)


@nb.njit(cache=True)
def _table_mismatch(rules: np.ndarray, bits: int, lut: np.ndarray, n_labels: int,
                    confusion: np.ndarray) -> None:
    # confusion[exact, table] over all 2^24 colours
    sh = 8 - bits
    for r in range(256):
        for g in range(256):
            base = ((r >> sh) << (2 * bits)) | ((g >> sh) << bits)
            for b in range(256):
                e = _label_exact(float(r), float(g), float(b), rules)
                t = lut[base | (b >> sh)]
                confusion[e, t] += 1


@nb.njit(cache=True)
def classify_kernel(img: np.ndarray, lut: np.ndarray, bits: int, out: np.ndarray) -> None:
    """Label every pixel of ``img`` (H, W, 3 uint8 RGB) by the table into ``out`` (H, W)."""
    sh = 8 - bits
    b2 = 2 * bits
    for i in range(img.shape[0]):
        for j in range(img.shape[1]):
            out[i, j] = lut[((img[i, j, 0] >> sh) << b2) | ((img[i, j, 1] >> sh) << bits)
                            | (img[i, j, 2] >> sh)]


@nb.njit(cache=True)
def _classify_exact_kernel(img: np.ndarray, rules: np.ndarray, out: np.ndarray) -> None:
    for i in range(img.shape[0]):
        for j in range(img.shape[1]):
            out[i, j] = _label_exact(float(img[i, j, 0]), float(img[i, j, 1]),
                                     float(img[i, j, 2]), rules)


# --- public API ---------------------------------------------------------------------------------

def rgb_to_hsv(rgb: np.ndarray) -> np.ndarray:
    """HSV (..., 3) of RGB colours (..., 3), 0-255 per channel, with this module's convention:
    hue [deg, 0-360), saturation [0-1], value [0-1]."""
    a = np.asarray(rgb, dtype=np.float64)
    if a.shape[-1:] != (3,):
        raise ParameterError(f"rgb must have a last axis of length 3, got shape {a.shape}")
    flat = np.ascontiguousarray(a.reshape(-1, 3))
    out = np.empty_like(flat)
    _rgb_to_hsv_many(flat, out)
    return out.reshape(a.shape)


def check_image(image: np.ndarray, name: str = "image") -> np.ndarray:
    """Return ``image`` as a C-contiguous (H, W, 3) uint8 array or raise naming the problem."""
    if not isinstance(image, np.ndarray):
        raise ParameterError(f"{name} must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise ParameterError(f"{name} must be uint8 RGB, got dtype {image.dtype}")
    if image.ndim != 3 or image.shape[2] != 3 or image.shape[0] < 1 or image.shape[1] < 1:
        raise ParameterError(f"{name} must have shape (H, W, 3), got {image.shape}")
    if not image.flags.c_contiguous:
        image = np.ascontiguousarray(image)
    return image


@dataclass(frozen=True)
class TableError:
    """How much a reduced table disagrees with the exact HSV rule.

    Attributes
    ----------
    bits : int
        Bits per channel of the table.
    fraction_all_colours : float
        Fraction of all 2^24 RGB colours whose table label differs from the
        exact rule's [-].
    confusion : ndarray, shape (K+1, K+1)
        Counts of colours by (exact label, table label) over all 2^24 colours.
    """

    bits: int
    fraction_all_colours: float
    confusion: np.ndarray

    def per_class(self) -> list[dict[str, float]]:
        """False-negative and false-positive rates per class, relative to the class size."""
        out = []
        for k in range(1, self.confusion.shape[0]):
            n = self.confusion[k].sum()
            fn = n - self.confusion[k, k]
            fp = self.confusion[:, k].sum() - self.confusion[k, k]
            out.append({"label": k, "n_colours": int(n),
                        "false_negative": float(fn / n) if n else 0.0,
                        "false_positive": float(fp / n) if n else 0.0})
        return out

    def to_dict(self) -> dict:
        """JSON-ready summary."""
        return {"bits": self.bits, "fraction_all_colours": self.fraction_all_colours,
                "per_class": self.per_class()}


class ColourClassifier:
    """HSV colour rules compiled into an RGB -> label lookup table.

    Parameters
    ----------
    rules : sequence of HueRule
        Rule k gets label k + 1, background is 0.
    bits : int
        Bits kept per channel, 1..8 (table of 2^(3 bits) uint8 entries).
    fill : {"centre", "majority"}
        How a table bin gets its label (see the module docstring).
    coarse_bits : int
        Bits per channel of a second, small table for coarse searches (4 bits:
        4 KiB, which stays in the L1 cache when the frame streams through it);
        its bins take the majority label of the fine table's bins inside them, so
        a coarse pass still sees the balls.

    Building both tables takes 13-25 ms for 6 bits on a 2-core machine (2^18
    rule evaluations, 2^18 look-ups); ``fill="majority"`` evaluates the rule
    at all 2^24 colours, about 0.7 s more.
    """

    def __init__(self, rules: Sequence[HueRule], bits: int = 6, fill: str = "centre",
                 coarse_bits: int = 4) -> None:
        rules = tuple(rules)
        if not rules or not all(isinstance(r, HueRule) for r in rules):
            raise ParameterError("ColourClassifier needs at least one HueRule")
        if len(rules) > MAX_CLASSES:
            raise ParameterError(f"at most {MAX_CLASSES} colour classes, got {len(rules)}")
        if isinstance(bits, bool) or not isinstance(bits, int) or not 1 <= bits <= 8:
            raise ParameterError(f"bits must be an integer in 1..8, got {bits!r}")
        if fill not in ("centre", "majority"):
            raise ParameterError(f"fill must be 'centre' or 'majority', got {fill!r}")
        self.rules = rules
        self.bits = bits
        self.fill = fill if bits < 8 else "centre"
        self._rule_array = np.array([[r.hue_deg, r.hue_tol_deg, r.s_min, r.v_min]
                                     for r in rules], dtype=np.float64)
        self.lut = np.empty(1 << (3 * bits), dtype=np.uint8)
        if self.fill == "centre":
            _build_centre(self._rule_array, bits, self.lut)
        else:  # every colour's exact label, then the majority of each bin
            full = np.empty(1 << 24, dtype=np.uint8)
            _build_centre(self._rule_array, 8, full)
            _coarse_from_fine(full, 8, bits, len(rules), self.lut)
        if isinstance(coarse_bits, bool) or not isinstance(coarse_bits, int) \
                or not 1 <= coarse_bits <= bits:
            raise ParameterError(f"coarse_bits must be an integer in 1..bits, got "
                                 f"{coarse_bits!r}")
        self.coarse_bits = coarse_bits
        self.coarse_lut = np.empty(1 << (3 * coarse_bits), dtype=np.uint8)
        if coarse_bits == bits:
            self.coarse_lut[:] = self.lut
        else:
            _coarse_from_fine(self.lut, bits, coarse_bits, len(rules), self.coarse_lut)

    @property
    def n_classes(self) -> int:
        """Number of colour classes (labels 1..n_classes)."""
        return len(self.rules)

    @property
    def names(self) -> tuple[str, ...]:
        """Class names in label order (label k + 1 is ``names[k]``)."""
        return tuple(r.name for r in self.rules)

    def index(self, name: str) -> int:
        """Zero-based class index of a class name."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ParameterError(f"no colour class {name!r}; classes are {self.names}") from None

    def classify(self, image: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Labels of every pixel by table look-up.

        Parameters
        ----------
        image : ndarray, (H, W, 3) uint8 RGB
        out : ndarray, (H, W) uint8, optional
            Where to write (no allocation).

        Returns
        -------
        ndarray, (H, W) uint8
            0 background, k + 1 for rule k.
        """
        image = check_image(image)
        if out is None:
            out = np.empty(image.shape[:2], np.uint8)
        elif out.shape != image.shape[:2] or out.dtype != np.uint8:
            raise ParameterError(f"out must be uint8 of shape {image.shape[:2]}, got "
                                 f"{out.dtype} {out.shape}")
        classify_kernel(image, self.lut, self.bits, out)
        return out

    def classify_exact(self, image: np.ndarray) -> np.ndarray:
        """Labels by the exact HSV rule (the reference the table approximates)."""
        image = check_image(image)
        out = np.empty(image.shape[:2], np.uint8)
        _classify_exact_kernel(image, self._rule_array, out)
        return out

    def table_error(self) -> TableError:
        """Disagreement of the table with the exact rule over all 2^24 RGB colours."""
        k = self.n_classes + 1
        conf = np.zeros((k, k), np.int64)
        _table_mismatch(self._rule_array, self.bits, self.lut, self.n_classes, conf)
        return TableError(self.bits, float(1.0 - np.trace(conf) / conf.sum()), conf)

    def pixel_error(self, images: Sequence[np.ndarray]) -> float:
        """Fraction of the pixels of ``images`` the table labels differently from the rule."""
        bad = 0
        total = 0
        for im in images:
            bad += int(np.count_nonzero(self.classify(im) != self.classify_exact(im)))
            total += im.shape[0] * im.shape[1]
        return bad / total if total else math.nan

    def with_rules(self, rules: Sequence[HueRule]) -> ColourClassifier:
        """A classifier with other rules and the same table layout."""
        return ColourClassifier(rules, self.bits, self.fill)

    def to_dict(self) -> dict:
        """The rules and table layout (the table itself is rebuilt on load)."""
        return {"bits": self.bits, "fill": self.fill, "rules": [r.to_dict() for r in self.rules]}

    @classmethod
    def from_dict(cls, d: dict) -> ColourClassifier:
        """Inverse of :meth:`to_dict`."""
        return cls([HueRule.from_dict(r) for r in d["rules"]], int(d.get("bits", 6)),
                   str(d.get("fill", "centre")))
