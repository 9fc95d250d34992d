"""Writing (and reading back) printable meshes: binary STL and 3MF.

Both files are in millimetres, the unit slicers assume for STL and that 3MF
states.  STL goes through trimesh; 3MF is written here directly (the core
specification's zip of three XML parts), because trimesh's 3MF exporter needs
networkx, which the package does not depend on.  The tests read the files back
with lib3mf, the 3MF Consortium's reference library, in strict mode.
"""

from __future__ import annotations

import io
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import trimesh

from magman.outputs import atomic_path, write_atomic
from magman.params import ParameterError

FORMATS = (".stl", ".3mf")
"""File suffixes :func:`write_mesh` understands."""

_NS_3MF = "http://schemas.microsoft.com/3dmanufacturing/core/2015/02"

_CONTENT_TYPES = """<?xml version="1.0" encoding="UTF-8"?>
<Types xmlns="http://schemas.openxmlformats.org/package/2006/content-types">
 <Default Extension="rels" ContentType="application/vnd.openxmlformats-package.relationships+xml"/>
 <Default Extension="model" ContentType="application/vnd.ms-package.3dmanufacturing-3dmodel+xml"/>
</Types>
"""

_RELS = """<?xml version="1.0" encoding="UTF-8"?>
<Relationships xmlns="http://schemas.openxmlformats.org/package/2006/relationships">
 <Relationship Target="/3D/3dmodel.model" Id="rel0" Type="http://schemas.microsoft.com/3dmanufacturing/2013/01/3dmodel"/>
</Relationships>
"""

_ZIP_TIME = (1980, 1, 1, 0, 0, 0)
"""The time stamp of every part of a 3MF file (the zip format's earliest)."""


def mesh_format(path: str | Path) -> str:
    """The format of ``path`` from its suffix ('.stl' or '.3mf').

    Raises
    ------
    ParameterError
        If the suffix is neither, or the file's folder does not exist.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise ParameterError(f"output file {str(path)!r} must end in .stl or .3mf")
    if not path.parent.is_dir():
        raise ParameterError(f"output folder {str(path.parent)!r} does not exist")
    return suffix


def _model_xml(vertices: np.ndarray, faces: np.ndarray, title: str) -> bytes:
    buf = io.StringIO()
    buf.write('<?xml version="1.0" encoding="UTF-8"?>\n')
    buf.write(f'<model unit="millimeter" xml:lang="en-US" xmlns="{_NS_3MF}">\n')
    safe = (title.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;"))
    buf.write(f' <metadata name="Title">{safe}</metadata>\n')
    buf.write(' <resources>\n  <object id="1" type="model">\n   <mesh>\n    <vertices>\n')
    # 9 significant digits keep a 200 mm part exact to ~1e-6 mm.
    buf.writelines(f'     <vertex x="{x:.9g}" y="{y:.9g}" z="{z:.9g}"/>\n'
                   for x, y, z in vertices)
    buf.write('    </vertices>\n    <triangles>\n')
    buf.writelines(f'     <triangle v1="{a}" v2="{b}" v3="{c}"/>\n' for a, b, c in faces)
    buf.write('    </triangles>\n   </mesh>\n  </object>\n </resources>\n')
    buf.write(' <build>\n  <item objectid="1"/>\n </build>\n</model>\n')
    return buf.getvalue().encode("utf-8")


def write_mesh(mesh: trimesh.Trimesh, path: str | Path, title: str = "magman part") -> Path:
    """Write a closed ``mesh`` [mm] as binary STL or 3MF by the suffix; returns the path.

    ``title`` goes into a 3MF file's metadata.

    Raises
    ------
    ParameterError
        See :func:`mesh_format`.
    """
    path = Path(path)
    fmt = mesh_format(path)
    if fmt == ".stl":
        write_atomic(path, trimesh.exchange.stl.export_stl(mesh))
        return path
    parts = (("[Content_Types].xml", _CONTENT_TYPES), ("_rels/.rels", _RELS),
             ("3D/3dmodel.model", _model_xml(np.asarray(mesh.vertices), np.asarray(mesh.faces),
                                             title)))
    with atomic_path(path) as tmp, zipfile.ZipFile(tmp, "w") as z:
        for name, text in parts:  # a fixed time stamp: the same mesh gives the same bytes
            z.writestr(zipfile.ZipInfo(name, _ZIP_TIME), text, zipfile.ZIP_DEFLATED)
    return path


def read_3mf(path: str | Path) -> tuple[np.ndarray, np.ndarray, str]:
    """Vertices, faces and unit of the first object of a 3MF file (core spec only)."""
    with zipfile.ZipFile(path) as z:
        root = ET.fromstring(z.read("3D/3dmodel.model"))
    ns = {"m": _NS_3MF}
    mesh = root.find("m:resources/m:object/m:mesh", ns)
    if mesh is None:
        raise ValueError(f"{path}: no mesh object")
    v = np.array([[float(e.get(k)) for k in ("x", "y", "z")]
                  for e in mesh.iterfind("m:vertices/m:vertex", ns)])
    f = np.array([[int(e.get(k)) for k in ("v1", "v2", "v3")]
                  for e in mesh.iterfind("m:triangles/m:triangle", ns)], dtype=np.int64)
    return v, f, root.get("unit", "millimeter")
