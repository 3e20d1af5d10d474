"""Point-cloud files -> (N, 3) float arrays: .npy, .ply (ascii / binary, either endianness), .pcd
(ascii / binary). Only x, y, z are read; other properties and elements are skipped. Written here
because neither Open3D nor PCL is available as a pinned dependency.
"""

from __future__ import annotations

import io
import warnings
from pathlib import Path

import numpy as np


class CloudFormatError(ValueError):
    """A point-cloud file that cannot be read; the message names the file and what was expected."""


_PLY_TYPES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}


def read_cloud(path, dtype=np.float64) -> np.ndarray:
    """Read a point cloud (.npy, .ply, .pcd) as (N, 3) ``dtype``. Raises CloudFormatError with the reason."""
    path = Path(path)
    if not path.is_file():
        raise CloudFormatError(f"point cloud {path} does not exist")
    suffix = path.suffix.lower()
    readers = {".npy": _read_npy, ".ply": _read_ply, ".pcd": _read_pcd}
    if suffix not in readers:
        raise CloudFormatError(f"point cloud {path}: unknown extension {suffix!r}; expected .npy, .ply or .pcd")
    points = readers[suffix](path)
    if points.ndim != 2 or points.shape[1] != 3:
        raise CloudFormatError(f"point cloud {path}: expected (N, 3) points, got shape {points.shape}")
    return np.ascontiguousarray(points, dtype=dtype)


def _read_npy(path: Path) -> np.ndarray:
    try:
        a = np.load(path, allow_pickle=False)
    except ValueError as err:
        raise CloudFormatError(f"point cloud {path}: not a plain .npy array ({err})") from err
    if a.ndim != 2 or a.shape[1] < 3 or len(a) == 0:
        raise CloudFormatError(f"point cloud {path}: expected an (N, 3+) array with N > 0, got shape {a.shape}")
    return np.asarray(a[:, :3], dtype=np.float64)


def _header_lines(f, path: Path, end: bytes, limit: int = 200) -> list[str]:
    lines = []
    for _ in range(limit):
        raw = f.readline()
        if not raw:
            raise CloudFormatError(f"point cloud {path}: file ends inside the header")
        line = raw.decode("ascii", errors="replace").strip()
        lines.append(line)
        if line.startswith(end.decode()):
            return lines
    raise CloudFormatError(f"point cloud {path}: no {end.decode()!r} line in the first {limit} header lines")


def _read_ply(path: Path) -> np.ndarray:
    with open(path, "rb") as f:
        if f.readline().strip() != b"ply":
            raise CloudFormatError(f"point cloud {path}: missing the 'ply' magic line")
        header = _header_lines(f, path, b"end_header")
        fmt: str | None = None
        elements: list[tuple[str, int, list]] = []  # (name, count, [(prop name, dtype | ('list', ct, it))])
        for line in header:
            words = line.split()
            if not words or words[0] in ("comment", "obj_info", "end_header"):
                continue
            if words[0] == "format":
                fmt = words[1]
            elif words[0] == "element":
                elements.append((words[1], int(words[2]), []))
            elif words[0] == "property" and elements:
                if words[1] == "list":
                    elements[-1][2].append((words[4], ("list", _ply_type(words[2], path), _ply_type(words[3], path))))
                else:
                    elements[-1][2].append((words[2], _ply_type(words[1], path)))
        if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
            raise CloudFormatError(f"point cloud {path}: PLY format {fmt!r}; expected ascii or binary_*_endian")
        body = f.read()
    for name, count, props in elements:
        if name == "vertex":
            return _ply_vertices(body, fmt, count, props, path)
        body = _skip_ply_element(body, fmt, count, props, path)
    raise CloudFormatError(f"point cloud {path}: PLY has no 'vertex' element")


def _ply_type(name: str, path: Path) -> str:
    if name not in _PLY_TYPES:
        raise CloudFormatError(f"point cloud {path}: unknown PLY property type {name!r}")
    return _PLY_TYPES[name]


def _xyz_columns(names: list[str], path: Path) -> list[int]:
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise CloudFormatError(f"point cloud {path}: no {', '.join(missing)} field; fields are {names}")
    return [names.index(c) for c in "xyz"]


def _ascii_rows(body: bytes, count: int, columns: list[int], what: str, path: Path) -> np.ndarray:
    """Columns ``columns`` of the first ``count`` non-blank rows of an ascii body, as float64. numpy's C
    parser: a map of 10M points reads in seconds, where a list of strings a row took minutes and GBs."""
    with warnings.catch_warnings():  # blank rows are skipped, not counted (what numpy warns about)
        warnings.simplefilter("ignore", UserWarning)
        try:
            rows = np.loadtxt(io.BytesIO(body), dtype=np.float64, usecols=columns, max_rows=count, ndmin=2)
        except ValueError as err:
            raise CloudFormatError(f"point cloud {path}: unreadable ascii {what} ({err})") from None
    if len(rows) < count:
        raise CloudFormatError(f"point cloud {path}: header says {count} {what}, file has {len(rows)}")
    return rows


def _ply_vertices(body: bytes, fmt: str, count: int, props: list, path: Path) -> np.ndarray:
    names = [p[0] for p in props]
    cols = _xyz_columns(names, path)
    if count == 0:
        raise CloudFormatError(f"point cloud {path}: the PLY has 0 vertices; expected at least one point")
    if any(isinstance(p[1], tuple) for p in props):
        raise CloudFormatError(f"point cloud {path}: list properties in the vertex element are not supported")
    if fmt == "ascii":
        return _ascii_rows(body, count, cols, "vertices", path)
    order = "<" if fmt == "binary_little_endian" else ">"
    dtype = np.dtype([(n, order + t) for n, t in props])
    if len(body) < count * dtype.itemsize:
        raise CloudFormatError(
            f"point cloud {path}: truncated: {count} vertices of {dtype.itemsize} bytes "
            f"need {count * dtype.itemsize} bytes, file has {len(body)}"
        )
    data = np.frombuffer(body, dtype=dtype, count=count)
    return np.stack([data[c].astype(np.float64) for c in "xyz"], axis=1)


def _skip_ply_element(body: bytes, fmt: str, count: int, props: list, path: Path) -> bytes:
    """Drop an element that comes before 'vertex' (rare, but legal)."""
    if fmt == "ascii":
        lines = body.split(b"\n", count)
        return lines[count] if len(lines) > count else b""
    if any(isinstance(p[1], tuple) for p in props):
        raise CloudFormatError(f"point cloud {path}: a binary list element before 'vertex' is not supported")
    size = sum(np.dtype(t).itemsize for _, t in props)
    return body[count * size :]


_PCD_TYPES = {
    ("F", 4): "f4",
    ("F", 8): "f8",
    ("I", 1): "i1",
    ("I", 2): "i2",
    ("I", 4): "i4",
    ("I", 8): "i8",
    ("U", 1): "u1",
    ("U", 2): "u2",
    ("U", 4): "u4",
    ("U", 8): "u8",
}


def _read_pcd(path: Path) -> np.ndarray:
    with open(path, "rb") as f:
        header = _header_lines(f, path, b"DATA")
        body = f.read()
    fields = {}
    for line in header:
        words = line.split()
        if words and not words[0].startswith("#"):
            fields[words[0].upper()] = words[1:]
    for key in ("FIELDS", "SIZE", "TYPE", "POINTS", "DATA"):
        if key not in fields:
            raise CloudFormatError(f"point cloud {path}: PCD header has no {key} line")
    names, sizes, types = fields["FIELDS"], [int(s) for s in fields["SIZE"]], fields["TYPE"]
    counts = [int(c) for c in fields.get("COUNT", ["1"] * len(names))]
    if not len(names) == len(sizes) == len(types) == len(counts):
        raise CloudFormatError(f"point cloud {path}: FIELDS / SIZE / TYPE / COUNT lengths differ")
    n, mode = int(fields["POINTS"][0]), fields["DATA"][0].lower()
    cols = _xyz_columns(names, path)
    if n == 0:
        raise CloudFormatError(f"point cloud {path}: the PCD has POINTS 0; expected at least one point")
    if mode == "ascii":
        offsets = np.cumsum([0] + counts)  # a field of COUNT c spans c columns
        points = _ascii_rows(body, n, [int(offsets[c]) for c in cols], "points", path)
    elif mode == "binary":
        parts = []
        for name, size, typ, count in zip(names, sizes, types, counts, strict=True):
            if (typ.upper(), size) not in _PCD_TYPES:
                raise CloudFormatError(f"point cloud {path}: field {name} has unknown TYPE {typ} SIZE {size}")
            parts.append((name, "<" + _PCD_TYPES[(typ.upper(), size)], (count,) if count > 1 else ()))
        dtype = np.dtype([(nm, t, shape) if shape else (nm, t) for nm, t, shape in parts])
        if len(body) < n * dtype.itemsize:
            raise CloudFormatError(
                f"point cloud {path}: truncated: {n} points need {n * dtype.itemsize} bytes, file has {len(body)}"
            )
        records = np.frombuffer(body, dtype=dtype, count=n)
        points = np.stack([records[c].astype(np.float64) for c in "xyz"], axis=1)
    else:
        raise CloudFormatError(
            f"point cloud {path}: PCD DATA {mode!r} is not supported; expected ascii or binary "
            f"(re-save binary_compressed clouds as binary)"
        )
    return points  # NaN points (organized clouds) are left for the Registrar to drop


def write_ply(path, points: np.ndarray, colors: np.ndarray | None = None) -> None:
    """(N, 3) points (+ (N, 3) uint8 RGB) as a binary little-endian PLY of float x, y, z (+ uchar red, green,
    blue), the layout ``read_cloud`` and common viewers read."""
    points = np.asarray(points, dtype="<f4").reshape(-1, 3)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    rows = np.empty(len(points), dtype=fields)
    rows["x"], rows["y"], rows["z"] = points.T
    props = "property float x\nproperty float y\nproperty float z\n"
    if colors is not None:
        rows["red"], rows["green"], rows["blue"] = np.asarray(colors, dtype=np.uint8).reshape(-1, 3).T
        props += "property uchar red\nproperty uchar green\nproperty uchar blue\n"
    header = f"ply\nformat binary_little_endian 1.0\nelement vertex {len(points)}\n{props}end_header\n"
    with open(path, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(rows.tobytes())
