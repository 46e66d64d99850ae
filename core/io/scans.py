"""Reading point clouds and scans: PLY, OBJ (trimesh), PCD (ASCII or binary), NPY.

Meshes give their vertices (and vertex normals); point clouds their points (and normals when
the file has them). Nothing is unpickled (``numpy.load(allow_pickle=False)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import UserInputError

SUFFIXES = (".ply", ".obj", ".pcd", ".npy")


@dataclass
class Scan:
    points: np.ndarray  #: (N, 3) points, or a mesh's vertices
    normals: np.ndarray | None = None
    faces: np.ndarray | None = None  #: (F, 3) when the file is a mesh
    viewpoint: np.ndarray | None = None  #: a PCD's VIEWPOINT (tx ty tz qw qx qy qz)


def read_scan(path: str | Path) -> Scan:
    """A scan file with what the fit can use: points, normals, a mesh's faces, a PCD viewpoint."""
    path = Path(path)
    if path.is_file() and path.suffix.lower() == ".pcd":
        try:
            pts, normals, viewpoint = _read_pcd(path, with_viewpoint=True)
        except UserInputError:
            raise
        except Exception as exc:
            raise UserInputError(f"{path.name} could not be read ({type(exc).__name__}: {exc})") from exc
        return Scan(pts, normals, None, viewpoint)
    if path.is_file() and path.suffix.lower() in (".ply", ".obj"):
        try:
            import trimesh

            geom = trimesh.load(path, process=False)
            if isinstance(geom, trimesh.Scene):
                geom = geom.to_geometry() if hasattr(geom, "to_geometry") else geom.dump(concatenate=True)
            if isinstance(geom, trimesh.Trimesh) and len(geom.faces):
                # no vertex normals: a mesh scan is sampled by area with its faces' normals (computing
                # them for a 3.4 M-vertex mesh doubled the read's memory)
                return Scan(np.asarray(geom.vertices, dtype=np.float64), None, np.asarray(geom.faces, dtype=np.int64))
        except Exception as exc:
            raise UserInputError(f"{path.name} could not be read ({type(exc).__name__}: {exc})") from exc
    points, normals = read_cloud(path)
    return Scan(points, normals)


def read_cloud(path: str | Path) -> tuple[np.ndarray, np.ndarray | None]:
    """(points (N, 3), normals (N, 3) or None) from a scan file."""
    path = Path(path)
    if not path.is_file():
        raise UserInputError(f"{path} does not exist")
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise UserInputError(f"{path.name}: unsupported file type; use {', '.join(SUFFIXES)}")
    try:
        if suffix == ".npy":
            arr = np.load(path, allow_pickle=False)
            if arr.ndim != 2 or arr.shape[1] not in (3, 6):
                raise UserInputError(f"{path.name}: expected an (N, 3) or (N, 6) array, got {arr.shape}")
            return arr[:, :3].astype(np.float64), arr[:, 3:6].astype(np.float64) if arr.shape[1] == 6 else None
        if suffix == ".pcd":
            return _read_pcd(path)
        import trimesh

        geom = trimesh.load(path, process=False)
        if isinstance(geom, trimesh.Scene):
            geom = geom.to_geometry() if hasattr(geom, "to_geometry") else geom.dump(concatenate=True)
        if isinstance(geom, trimesh.Trimesh):
            normals = np.asarray(geom.vertex_normals) if len(geom.faces) else None
            return np.asarray(geom.vertices, dtype=np.float64), normals
        if isinstance(geom, trimesh.PointCloud):
            normals = geom.metadata.get("normals") if hasattr(geom, "metadata") else None
            return np.asarray(geom.vertices, dtype=np.float64), normals
        raise UserInputError(f"{path.name}: no points found")
    except UserInputError:
        raise
    except Exception as exc:  # a broken file of any kind: say which and why
        raise UserInputError(f"{path.name} could not be read ({type(exc).__name__}: {exc})") from exc


def _read_pcd(path: Path, with_viewpoint: bool = False):
    raw = path.read_bytes()
    header: dict[str, list[str]] = {}
    pos = 0
    while True:
        end = raw.index(b"\n", pos)
        line = raw[pos:end].decode("ascii", "replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            break
    fields = header["FIELDS"]
    sizes = [int(s) for s in header["SIZE"]]
    types = header["TYPE"]
    counts = [int(c) for c in header.get("COUNT", ["1"] * len(fields))]
    n = int(header["POINTS"][0])
    kind = header["DATA"][0].lower()
    if kind == "ascii":
        data = np.loadtxt(raw[pos:].decode("ascii").splitlines(), ndmin=2)
    elif kind == "binary":
        dtype = np.dtype([(f, {"F": "f", "I": "i", "U": "u"}[t] + str(s), (c,)) if c > 1 else
                          (f, {"F": "f", "I": "i", "U": "u"}[t] + str(s)) for f, s, t, c in zip(fields, sizes, types, counts,
                                                                                               strict=True)])
        rec = np.frombuffer(raw, dtype=dtype, count=n, offset=pos)
        data = np.stack([rec[f].astype(np.float64) for f in fields], axis=1)
    else:
        raise UserInputError(f"{path.name}: PCD data '{kind}' is not supported (use ascii or binary)")
    col = {f: i for i, f in enumerate(fields)}
    if not {"x", "y", "z"} <= col.keys():
        raise UserInputError(f"{path.name}: PCD without x y z fields")
    pts = data[:, [col["x"], col["y"], col["z"]]]
    normals = None
    if {"normal_x", "normal_y", "normal_z"} <= col.keys():
        normals = data[:, [col["normal_x"], col["normal_y"], col["normal_z"]]]
    if not with_viewpoint:
        return pts, normals
    viewpoint = None
    if "VIEWPOINT" in header:
        vp = np.array([float(x) for x in header["VIEWPOINT"]])
        # PCL writes "0 0 0 1 0 0 0" when nothing is known: the sensor origin, which is still a camera
        viewpoint = vp if len(vp) == 7 else None
    return pts, normals, viewpoint


def write_pcd(path: str | Path, points: np.ndarray, normals: np.ndarray | None = None,
              viewpoint: tuple[float, ...] | None = None, rgb: np.ndarray | None = None,
              width: int | None = None, height: int = 1, binary: bool = False) -> None:
    """A PCD file as PCL writes it (for tests, benchmarks and the demo): ``viewpoint`` tx ty tz qw
    qx qy qz; ``rgb`` (N,) packed 0x00RRGGBB, stored as PCL's float field; ``width`` x ``height``
    for an organised cloud (NaN rows where a sensor had no return); ASCII or binary."""
    points = np.asarray(points, dtype=np.float64)
    cols = [points.astype(np.float32)]
    fields = ["x", "y", "z"]
    if normals is not None:
        cols.append(np.asarray(normals, dtype=np.float32))
        fields += ["normal_x", "normal_y", "normal_z"]
    if rgb is not None:
        cols.append(np.asarray(rgb, dtype=np.uint32).view(np.float32)[:, None])
        fields.append("rgb")
    data = np.concatenate(cols, axis=1)
    k = len(fields)
    width = len(points) if width is None else int(width)
    if width * height != len(points):
        raise ValueError(f"width x height ({width} x {height}) is not the number of points ({len(points)})")
    head = (f"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {' '.join(fields)}\n"
            f"SIZE {' '.join(['4'] * k)}\nTYPE {' '.join(['F'] * k)}\nCOUNT {' '.join(['1'] * k)}\n"
            f"WIDTH {width}\nHEIGHT {height}\n"
            + f"VIEWPOINT {' '.join(f'{x:g}' for x in (viewpoint if viewpoint is not None else (0, 0, 0, 1, 0, 0, 0)))}\n"
            + f"POINTS {len(points)}\nDATA {'binary' if binary else 'ascii'}\n")
    with open(path, "wb") as fh:
        fh.write(head.encode("ascii"))
        if binary:
            fh.write(np.ascontiguousarray(data, dtype="<f4").tobytes())
        else:
            text = [data[:, :k - 1] if rgb is not None else data]
            body = np.char.mod("%.6g", text[0].astype(np.float64))
            rows = [" ".join(r) for r in body]
            if rgb is not None:  # PCL prints the packed colour as the float whose bits it is
                rows = [f"{r} {c:.9g}" for r, c in zip(rows, data[:, -1].astype(np.float64), strict=True)]
            fh.write(("\n".join(rows) + "\n").encode("ascii"))


def read_cloud_folder(folder: str | Path) -> list[np.ndarray | None]:
    """A sequence: every PLY/OBJ/PCD/NPY file of ``folder`` in name order, as points; a file that
    cannot be read becomes None (a frame for the tracker to skip and report, not a failure)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise UserInputError(f"{folder} is not a folder")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in SUFFIXES)
    if not files:
        raise UserInputError(f"no {', '.join(SUFFIXES)} files in {folder}")
    clouds: list[np.ndarray | None] = []
    for f in files:
        try:
            clouds.append(read_cloud(f)[0])
        except Exception:  # any damage to one frame's file
            clouds.append(None)
    return clouds
