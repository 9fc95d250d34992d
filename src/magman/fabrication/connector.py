"""The interconnecting part (Sec 2.4.2, Fig. 2.3): two pegs joined by a horizontal link.

A peg of diameter 8.0 mm enters a mounting hole of the surface (8.2 mm); the
other enters the rack.  The two holes cannot lie above each other, so the pegs
are joined by a horizontal link whose length (peg centre to peg centre) is a
parameter.  By default the pegs point in opposite directions (one up into the
surface, one down into the rack); ``opposite=False`` puts both on the top.

The link is a stadium (the hull of two discs of its width around the peg
axes), extruded to its thickness; the part is in the mounting orientation with
the link's underside at z = 0.  Pegs are polygons *inscribed* in the nominal
circle, so a peg is never thicker than specified; the side count follows the
chord tolerance as for the bowl's holes.  Mesh in millimetres, parameters SI.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields

import manifold3d as mf
import numpy as np
import trimesh

from magman.fabrication.checks import first_hits, fits_build_volume, overhang_deg
from magman.fabrication.solid import MM, ULTIMAKER2_BUILD_VOLUME_M, manifold_mesh, polygon_sides
from magman.params import ParameterError, check_positive


@dataclass(frozen=True)
class ConnectorParams:
    """Dimensions of the connector [m].

    Attributes
    ----------
    link_length_m : float
        Distance between the pegs' axes [m]; 30 mm (adjust to the rack).
    peg_diameter_m : float
        Peg diameter [m]; 8.0 mm (Sec 2.4.2).
    peg_length_m : float
        Length of each peg above/below the link [m]; 4.5 mm, less than the 5 mm
        hole so that the link, not the peg's end, bears on the surface.
    link_width_m, link_thickness_m : float
        Width and thickness of the link [m]; 12 mm and 4 mm.
    opposite : bool
        Pegs on opposite faces of the link (True) or both on top.
    hole_diameter_m, hole_depth_m : float
        The mounting hole the pegs must fit [m]; 8.2 mm and 5 mm.
    chord_tol_m : float
        Largest sagitta of the peg and link polygons [m].
    density_kg_m3 : float
        Filament density [kg/m^3]; PLA 1240.
    build_volume_m : tuple of float
        Printer build volume [m].
    """

    link_length_m: float = 0.030
    peg_diameter_m: float = 0.008
    peg_length_m: float = 0.0045
    link_width_m: float = 0.012
    link_thickness_m: float = 0.004
    opposite: bool = True
    hole_diameter_m: float = 0.0082
    hole_depth_m: float = 0.005
    chord_tol_m: float = 2e-5
    density_kg_m3: float = 1240.0
    build_volume_m: tuple[float, float, float] = field(default=ULTIMAKER2_BUILD_VOLUME_M)

    def __post_init__(self) -> None:
        pre = "connector"
        for f in fields(self):
            if f.name not in ("opposite", "build_volume_m"):
                check_positive(f"{pre}.{f.name}", getattr(self, f.name))
        if self.peg_diameter_m >= self.hole_diameter_m:
            raise ParameterError(
                f"{pre}.peg_diameter_m = {self.peg_diameter_m!r} m does not fit the hole of "
                f"{pre}.hole_diameter_m = {self.hole_diameter_m!r} m")
        if self.peg_length_m > self.hole_depth_m:
            raise ParameterError(
                f"{pre}.peg_length_m = {self.peg_length_m!r} m is longer than the hole is deep "
                f"({pre}.hole_depth_m = {self.hole_depth_m!r} m): the link would not seat")
        if self.link_width_m <= self.peg_diameter_m:
            raise ParameterError(
                f"{pre}.link_width_m = {self.link_width_m!r} m must exceed the peg diameter "
                f"{self.peg_diameter_m!r} m")
        if not self.opposite and self.link_length_m <= self.peg_diameter_m:
            raise ParameterError(
                f"{pre}.link_length_m = {self.link_length_m!r} m: pegs on the same side must "
                f"be more than a peg diameter ({self.peg_diameter_m!r} m) apart")
        if len(self.build_volume_m) != 3:
            raise ParameterError(f"{pre}.build_volume_m must have 3 sides")
        ext = self.extents_m()
        if not fits_build_volume(np.array(ext), self.build_volume_m):
            raise ParameterError(
                f"{pre}.link_length_m = {self.link_length_m!r} m: a part of "
                f"{ext[0] * MM:.1f} x {ext[1] * MM:.1f} x {ext[2] * MM:.1f} mm does not fit the "
                f"build volume {' x '.join(f'{b * MM:g}' for b in self.build_volume_m)} mm")

    def extents_m(self) -> tuple[float, float, float]:
        """Bounding box (length, width, height) of the part [m]."""
        h = self.link_thickness_m + (2 if self.opposite else 1) * self.peg_length_m
        return (self.link_length_m + self.link_width_m, self.link_width_m, h)

    def segments(self, radius: float) -> int:
        """Polygon sides for a circle of ``radius`` [m] (:func:`~.solid.polygon_sides`)."""
        return polygon_sides(radius, self.chord_tol_m)

    def analytic_volume_m3(self) -> float:
        """Volume of the nominal part [m^3]: stadium slab + two cylinders."""
        w, length = self.link_width_m, self.link_length_m
        slab = (length * w + math.pi * (w / 2) ** 2) * self.link_thickness_m
        pegs = 2 * math.pi * (self.peg_diameter_m / 2) ** 2 * self.peg_length_m
        return slab + pegs

    def to_dict(self) -> dict[str, object]:
        """All parameters (SI)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass(frozen=True, eq=False)
class ConnectorSolid:
    """A built connector.

    Attributes
    ----------
    params : ConnectorParams
        Its dimensions.
    mesh : trimesh.Trimesh
        The part [mm], link underside at z = 0, peg axes at (0, 0) and (L, 0).
    """

    params: ConnectorParams
    mesh: trimesh.Trimesh

    def print_mesh(self) -> trimesh.Trimesh:
        """The mesh with its lowest point on the bed (z = 0) [mm]."""
        m = self.mesh.copy()
        m.apply_translation([0.0, 0.0, -float(m.bounds[0, 2])])
        return m


def build_connector(params: ConnectorParams | None = None) -> ConnectorSolid:
    """Build the connector of Fig. 2.3 as a watertight mesh (mm)."""
    p = ConnectorParams() if params is None else params
    w, length, t = p.link_width_m * MM, p.link_length_m * MM, p.link_thickness_m * MM
    n_link = p.segments(p.link_width_m / 2)
    ends = [mf.CrossSection.circle(w / 2, n_link),
            mf.CrossSection.circle(w / 2, n_link).translate((length, 0.0))]
    link = mf.CrossSection.batch_hull(ends).extrude(t)
    r = p.peg_diameter_m / 2 * MM
    n_peg = p.segments(p.peg_diameter_m / 2)
    lp = p.peg_length_m * MM
    overlap = 0.5 * t  # pegs reach into the link so the union is one body
    peg_a = mf.Manifold.cylinder(lp + overlap, r, r, n_peg).translate((0.0, 0.0, t - overlap))
    z_b = -lp if p.opposite else t - overlap
    peg_b = mf.Manifold.cylinder(lp + overlap, r, r, n_peg).translate((length, 0.0, z_b))
    solid = mf.Manifold.batch_boolean([link, peg_a, peg_b], mf.OpType.Add)
    return ConnectorSolid(p, manifold_mesh(solid))


@dataclass(frozen=True)
class ConnectorReport:
    """Print checks of a connector (SI unless the name says ``_mm``/``_deg``/``_g``)."""

    watertight: bool
    euler_number: int
    n_faces: int
    volume_m3: float
    analytic_volume_m3: float
    volume_rel_err: float
    filament_mass_g: float
    bounding_box_mm: tuple[float, float, float]
    build_volume_mm: tuple[float, float, float]
    fits_build_volume: bool
    link_length_mm: float
    peg_diameter_min_mm: float
    peg_diameter_max_mm: float
    radial_clearance_mm: float
    max_overhang_deg: float

    def to_dict(self) -> dict[str, object]:
        """Machine-readable form."""
        return asdict(self)

    def text(self) -> str:
        """The report for a person."""
        ok = {True: "yes", False: "NO"}
        bx, by, bz = self.bounding_box_mm
        return "\n".join([
            f"watertight        {ok[self.watertight]} (Euler number {self.euler_number}, "
            f"{self.n_faces} triangles)",
            f"volume            {self.volume_m3 * 1e6:.4f} cm^3 (analytic "
            f"{self.analytic_volume_m3 * 1e6:.4f} cm^3, rel. error {self.volume_rel_err:.2e})",
            f"filament          {self.filament_mass_g:.2f} g",
            f"bounding box      {bx:.2f} x {by:.2f} x {bz:.2f} mm: fits "
            f"{ok[self.fits_build_volume]}",
            f"link length       {self.link_length_mm:.3f} mm between peg axes (measured)",
            f"peg diameter      {self.peg_diameter_min_mm:.3f}-{self.peg_diameter_max_mm:.3f} "
            f"mm, radial clearance in the hole >= {self.radial_clearance_mm:.3f} mm",
            f"max overhang      {self.max_overhang_deg:.1f} deg lying as exported "
            f"(lowest point on the bed)",
        ])


def check_connector(solid: ConnectorSolid) -> ConnectorReport:
    """Measure a connector: closure, volume against the nominal, pegs by ray casts."""
    p = solid.params
    mesh = solid.mesh
    vol = float(mesh.volume) / MM**3
    vol_a = p.analytic_volume_m3()
    t, lp = p.link_thickness_m * MM, p.peg_length_m * MM
    length = p.link_length_m * MM
    # Rays towards each peg's axis at its mid-length, from 20 mm out; 2n directions so
    # that both the polygon's vertices and its sides' middles are seen.
    n = 2 * p.segments(p.peg_diameter_m / 2)
    ang = np.linspace(0.0, 2 * np.pi, n, endpoint=False) + 1e-9
    d = -np.column_stack([np.cos(ang), np.sin(ang), np.zeros(n)])
    z_a = t + 0.5 * lp
    z_b = -0.5 * lp if p.opposite else t + 0.5 * lp
    dias, axes = [], []
    for cx, z in ((0.0, z_a), (length, z_b)):
        o = np.column_stack([cx + 20 * np.cos(ang), 20 * np.sin(ang), np.full(n, z)])
        r = 20.0 - first_hits(mesh, o, d)[0]
        dias.append(r[: n // 2] + r[n // 2:])
        # The axis is where opposite radii balance (mean of the x of the hits).
        hits_x = o[:, 0] + d[:, 0] * (20.0 - r)
        axes.append(float(np.mean(hits_x)))
    dia = np.concatenate(dias)
    bed = float(mesh.bounds[0, 2])
    on_bed = (np.abs(mesh.vertices[:, 2] - bed) < 1e-6)[mesh.faces].all(axis=1)
    ov = overhang_deg(mesh.face_normals)
    ov[on_bed] = 0.0
    ext = mesh.extents / MM
    return ConnectorReport(
        watertight=bool(mesh.is_watertight), euler_number=int(mesh.euler_number),
        n_faces=int(len(mesh.faces)), volume_m3=vol, analytic_volume_m3=vol_a,
        volume_rel_err=abs(vol - vol_a) / vol_a, filament_mass_g=vol * p.density_kg_m3 * 1e3,
        bounding_box_mm=tuple(float(x) for x in mesh.extents),
        build_volume_mm=tuple(float(b) * MM for b in p.build_volume_m),
        fits_build_volume=fits_build_volume(ext, p.build_volume_m),
        link_length_mm=axes[1] - axes[0], peg_diameter_min_mm=float(dia.min()),
        peg_diameter_max_mm=float(dia.max()),
        radial_clearance_mm=0.5 * (p.hole_diameter_m * MM - float(dia.max())),
        max_overhang_deg=float(ov.max()))
