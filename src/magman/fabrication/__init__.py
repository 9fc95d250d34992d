"""Fabrication of the platform's printed parts (Sec 2.4): the bowl and its connector.

* :func:`build_bowl` turns a surface design into a watertight solid (wall along
  the outer normal, base cylinder, optional rim, mounting holes), faceted so
  that its top face stays within a chord tolerance of the design;
* :func:`check_bowl` measures it against the design (volume, deviation,
  overhangs, slopes, walls, holes, build volume) into a :class:`BowlReport`;
* :func:`build_connector` / :func:`check_connector`: the peg-and-link part of
  Fig. 2.3;
* :func:`write_mesh` writes STL or 3MF; :mod:`magman.fabrication.pictures`
  renders and draws the parts.

Parameters are SI; meshes and files are in millimetres.
"""

from magman.fabrication.checks import BowlReport, HoleMeasurement, check_bowl
from magman.fabrication.connector import (
    ConnectorParams,
    ConnectorReport,
    ConnectorSolid,
    build_connector,
    check_connector,
)
from magman.fabrication.meshio import read_3mf, write_mesh
from magman.fabrication.solid import BowlSolid, FabricationParams, build_bowl, validate

__all__ = [
    "BowlReport",
    "BowlSolid",
    "ConnectorParams",
    "ConnectorReport",
    "ConnectorSolid",
    "FabricationParams",
    "HoleMeasurement",
    "build_bowl",
    "build_connector",
    "check_bowl",
    "check_connector",
    "read_3mf",
    "validate",
    "write_mesh",
]
