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


# the fewest bytes an ascii row of x y z can take ("0 0 0\n"): a header declaring more rows than the body
# could hold is refused before anything is allocated
_MIN_ASCII_ROW = 6


def read_cloud(path, dtype=np.float64) -> np.ndarray:
    """Read a point cloud (.npy, .ply, .pcd) as (N, 3) ``dtype``. Raises CloudFormatError with the reason.
    Each reader checks what its header declares against the file's size before it allocates, and reads no
    more than the header declares."""
    path = Path(path)
    if path.is_dir():
        raise CloudFormatError(f"point cloud {path} is a directory; expected a .npy, .ply or .pcd file")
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
    with open(path, "rb") as f:
        try:
            version = np.lib.format.read_magic(f)
            read_header = (
                np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            )
            shape, _, dtype = read_header(f)
        except (ValueError, EOFError, OSError) as err:
            raise CloudFormatError(f"point cloud {path}: not a plain .npy array ({err or 'empty file'})") from None
        available = path.stat().st_size - f.tell()
    if dtype.kind not in "fiu" or dtype.hasobject:
        raise CloudFormatError(f"point cloud {path}: a .npy of {dtype}; expected numbers (float or int)")
    if len(shape) != 2 or shape[1] < 3 or shape[0] == 0:
        raise CloudFormatError(f"point cloud {path}: expected an (N, 3+) array with N > 0, got shape {shape}")
    _fits(
        path,
        f"{shape[0]} x {shape[1]} values of {dtype.itemsize} bytes",
        shape[0] * shape[1] * dtype.itemsize,
        available,
    )
    return np.asarray(np.load(path, mmap_mode="r", allow_pickle=False)[:, :3], dtype=np.float64)


def _fits(path: Path, what: str, need: int, available: int) -> None:
    """Refuse a header that declares more than the file holds (before allocating for it)."""
    if need > available:
        raise CloudFormatError(
            f"point cloud {path}: truncated or wrong header: it declares {what} ({need} bytes), the file holds "
            f"{available} bytes after the header"
        )


def _header_lines(f, path: Path, end: bytes, limit: int = 200) -> list[str]:
    lines = []
    for _ in range(limit):
        raw = f.readline(4096)
        if not raw:
            raise CloudFormatError(f"point cloud {path}: file ends inside the header")
        line = raw.decode("ascii", errors="replace").strip()
        lines.append(line)
        if line.startswith(end.decode()):
            return lines
    raise CloudFormatError(f"point cloud {path}: no {end.decode()!r} line in the first {limit} header lines")


def _count(text: str, what: str, path: Path) -> int:
    """A header's count: a non-negative integer."""
    try:
        value = int(text)
    except ValueError:
        raise CloudFormatError(f"point cloud {path}: {what} {text!r} is not an integer") from None
    if value < 0:
        raise CloudFormatError(f"point cloud {path}: {what} is {value}; expected a count >= 0")
    return value


def _ply_header(header: list[str], path: Path) -> tuple[str | None, list]:
    """(format, [(element name, count, [(property name, dtype | ('list', count type, item type))])])."""
    fmt: str | None = None
    elements: list[tuple[str, int, list]] = []
    for line in header:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info", "end_header"):
            continue
        try:
            if words[0] == "format":
                fmt = words[1]
            elif words[0] == "element":
                elements.append((words[1], _count(words[2], f"element {words[1]} count", path), []))
            elif words[0] == "property" and elements:
                if words[1] == "list":
                    elements[-1][2].append((words[4], ("list", _ply_type(words[2], path), _ply_type(words[3], path))))
                else:
                    elements[-1][2].append((words[2], _ply_type(words[1], path)))
        except IndexError:
            raise CloudFormatError(
                f"point cloud {path}: PLY header line {line!r} is incomplete; expected 'format FMT VERSION', "
                "'element NAME COUNT' or 'property TYPE NAME'"
            ) from None
    return fmt, elements


def _read_ply(path: Path) -> np.ndarray:
    with open(path, "rb") as f:
        if f.readline(16).strip() != b"ply":
            raise CloudFormatError(f"point cloud {path}: missing the 'ply' magic line")
        fmt, elements = _ply_header(_header_lines(f, path, b"end_header"), path)
        if fmt not in ("ascii", "binary_little_endian", "binary_big_endian"):
            raise CloudFormatError(f"point cloud {path}: PLY format {fmt!r}; expected ascii or binary_*_endian")
        available = path.stat().st_size - f.tell()
        for name, count, props in elements:
            if name == "vertex":
                return _ply_vertices(f, available, fmt, count, props, path)
            available -= _skip_ply_element(f, available, fmt, count, props, path)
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


def _ascii_rows(f, available: int, count: int, columns: list[int], what: str, path: Path) -> np.ndarray:
    """Columns ``columns`` of the first ``count`` non-blank rows of an ascii body read from ``f``, as float64.
    numpy's C parser: a map of 10M points reads in seconds, where a list of strings a row took minutes and GBs."""
    _fits(path, f"{count} ascii {what}", count * _MIN_ASCII_ROW, available)
    with warnings.catch_warnings():  # blank rows are skipped, not counted (what numpy warns about)
        warnings.simplefilter("ignore", UserWarning)
        try:
            rows = np.loadtxt(f, dtype=np.float64, usecols=columns, max_rows=count, ndmin=2)
        except ValueError as err:
            raise CloudFormatError(f"point cloud {path}: unreadable ascii {what} ({err})") from None
    if len(rows) < count:
        raise CloudFormatError(f"point cloud {path}: header says {count} {what}, file has {len(rows)}")
    return rows


def _ply_vertices(f, available: int, fmt: str, count: int, props: list, path: Path) -> np.ndarray:
    names = [p[0] for p in props]
    cols = _xyz_columns(names, path)
    if count == 0:
        raise CloudFormatError(f"point cloud {path}: the PLY has 0 vertices; expected at least one point")
    if any(isinstance(p[1], tuple) for p in props):
        raise CloudFormatError(f"point cloud {path}: list properties in the vertex element are not supported")
    if fmt == "ascii":
        return _ascii_rows(f, available, count, cols, "vertices", path)
    order = "<" if fmt == "binary_little_endian" else ">"
    dtype = np.dtype([(n, order + t) for n, t in props])
    _fits(path, f"{count} vertices of {dtype.itemsize} bytes", count * dtype.itemsize, available)
    data = np.frombuffer(f.read(count * dtype.itemsize), dtype=dtype, count=count)
    return np.stack([data[c].astype(np.float64) for c in "xyz"], axis=1)


def _skip_ply_element(f, available: int, fmt: str, count: int, props: list, path: Path) -> int:
    """Read past an element that comes before 'vertex' (rare, but legal); returns the bytes skipped."""
    if fmt == "ascii":
        start = f.tell()
        for _ in range(count):
            if not f.readline():
                raise CloudFormatError(f"point cloud {path}: the file ends inside a PLY element before 'vertex'")
        return f.tell() - start
    if any(isinstance(p[1], tuple) for p in props):
        raise CloudFormatError(f"point cloud {path}: a binary list element before 'vertex' is not supported")
    size = count * sum(np.dtype(t).itemsize for _, t in props)
    _fits(path, f"an element of {count} rows before 'vertex'", size, available)
    f.seek(size, io.SEEK_CUR)
    return size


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


def _pcd_header(header: list[str], path: Path) -> dict:
    fields = {}
    for line in header:
        words = line.split()
        if words and not words[0].startswith("#"):
            fields[words[0].upper()] = words[1:]
    for key in ("FIELDS", "SIZE", "TYPE", "POINTS", "DATA"):
        if not fields.get(key):
            raise CloudFormatError(f"point cloud {path}: PCD header has no {key} line (or an empty one)")
    return fields


def _read_pcd(path: Path) -> np.ndarray:
    with open(path, "rb") as f:
        fields = _pcd_header(_header_lines(f, path, b"DATA"), path)
        available = path.stat().st_size - f.tell()
        names, types = fields["FIELDS"], fields["TYPE"]
        sizes = [_count(s, "SIZE", path) for s in fields["SIZE"]]
        counts = [_count(c, "COUNT", path) for c in fields.get("COUNT", ["1"] * len(names))]
        if not len(names) == len(sizes) == len(types) == len(counts):
            raise CloudFormatError(f"point cloud {path}: FIELDS / SIZE / TYPE / COUNT lengths differ")
        n, mode = _count(fields["POINTS"][0], "POINTS", path), fields["DATA"][0].lower()
        cols = _xyz_columns(names, path)
        if n == 0:
            raise CloudFormatError(f"point cloud {path}: the PCD has POINTS 0; expected at least one point")
        if mode == "ascii":
            offsets = np.cumsum([0] + counts)  # a field of COUNT c spans c columns
            return _ascii_rows(f, available, n, [int(offsets[c]) for c in cols], "points", path)
        if mode != "binary":
            raise CloudFormatError(
                f"point cloud {path}: PCD DATA {mode!r} is not supported; expected ascii or binary "
                f"(re-save binary_compressed clouds as binary)"
            )
        parts = []
        for name, size, typ, count in zip(names, sizes, types, counts, strict=True):
            if (typ.upper(), size) not in _PCD_TYPES:
                raise CloudFormatError(f"point cloud {path}: field {name} has unknown TYPE {typ} SIZE {size}")
            parts.append((name, "<" + _PCD_TYPES[(typ.upper(), size)], (count,) if count > 1 else ()))
        dtype = np.dtype([(nm, t, shape) if shape else (nm, t) for nm, t, shape in parts])
        _fits(path, f"{n} points of {dtype.itemsize} bytes", n * dtype.itemsize, available)
        records = np.frombuffer(f.read(n * dtype.itemsize), dtype=dtype, count=n)
    # NaN points (organized clouds) are left for the Registrar to drop
    return np.stack([records[c].astype(np.float64) for c in "xyz"], axis=1)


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
