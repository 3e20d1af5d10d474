"""sensor_msgs/PointCloud2 <-> numpy.

Reading builds one numpy structured dtype from the message's fields (any offsets and order,
float32 or float64 coordinates, ``point_step`` padding and unrequested fields skipped, rows read
with ``row_step``) and views the data buffer through it: no per-point Python. Points with a NaN or
inf coordinate are dropped and counted. Colour is the PCL convention: a packed ``rgb``/``rgba``
field (float32 or uint32 holding 0x00RRGGBB), or separate ``r``, ``g``, ``b`` uint8 fields.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from msg_tools.errors import MessageError
from msg_tools.typestore import byte_buffer, bytes_field, header, make, msgtype_of, stamp_to_ns

# sensor_msgs/PointField datatype constants -> numpy type
DATATYPES = {
    1: np.int8,
    2: np.uint8,
    3: np.int16,
    4: np.uint16,
    5: np.int32,
    6: np.uint32,
    7: np.float32,
    8: np.float64,
}
DATATYPE_OF = {np.dtype(v): k for k, v in DATATYPES.items()}
PACKED_RGB = ("rgb", "rgba")


@dataclass
class Cloud:
    points: np.ndarray  # (N, 3) finite points
    rgb: np.ndarray | None = None  # (N, 3) uint8, when asked for and present
    fields: dict = field(default_factory=dict)  # requested extra fields, (N,) each
    dropped: int = 0  # points with a NaN / inf coordinate
    valid: np.ndarray | None = None  # (height * width,) bool: which message points were kept
    height: int = 1
    width: int = 0
    frame_id: str = ""
    stamp_ns: int = 0


def _field_layout(msg, what: str) -> dict:
    """name -> (offset, numpy dtype, count), every field checked against point_step."""
    point_step = int(msg.point_step)
    layout: dict[str, tuple[int, np.dtype | None, int]] = {}  # name -> (offset, dtype or None: unusable, count)
    for f in msg.fields:
        name, offset, count, datatype = str(f.name), int(f.offset), int(f.count), int(f.datatype)
        if datatype not in DATATYPES:
            layout[name] = (offset, None, count)  # unusable, harmful only if requested
            continue
        dtype = np.dtype(DATATYPES[datatype])
        end = offset + dtype.itemsize * max(count, 1)
        if end > point_step:
            raise MessageError(
                f"{what}: field {name!r} ends at byte {end} but point_step is {point_step}; "
                "point_step must cover every field"
            )
        layout[name] = (offset, dtype, count)
    return layout


def _require(layout: dict, name: str, what: str):
    if name not in layout:
        raise MessageError(f"{what}: no field {name!r}; fields are {list(layout)}")
    offset, dtype, count = layout[name]
    if dtype is None or count != 1:
        raise MessageError(
            f"{what}: field {name!r} has an unknown datatype or count {count}; expected one "
            "scalar of a sensor_msgs/PointField datatype"
        )
    return offset, dtype


def _rows(msg, what: str) -> np.ndarray:
    """The message's points as a (height * width, point_step) uint8 array (row padding removed)."""
    h, w, ps, rs = int(msg.height), int(msg.width), int(msg.point_step), int(msg.row_step)
    if rs < w * ps:
        raise MessageError(f"{what}: row_step {rs} is smaller than width x point_step = {w} x {ps}")
    data = byte_buffer(msg.data, what)
    if data.size != h * rs:
        raise MessageError(
            f"{what}: data has {data.size} bytes, expected height x row_step = "
            f"{h} x {rs} = {h * rs} (width {w} x point_step {ps} per row)"
        )
    rows = data.reshape(h, rs)[:, : w * ps] if rs != w * ps else data
    return np.ascontiguousarray(rows).reshape(h * w, ps)


def cloud_to_numpy(msg, rgb: bool = False, fields: tuple = (), dtype=np.float64) -> Cloud:
    """PointCloud2 -> Cloud with finite (N, 3) points (and rgb / extra fields when asked)."""
    what = f"{msgtype_of(msg)} (frame {msg.header.frame_id!r}, {msg.width}x{msg.height} points)"
    if int(msg.point_step) <= 0:
        raise MessageError(f"{what}: point_step must be positive, got {msg.point_step}")
    layout = _field_layout(msg, what)
    order = ">" if msg.is_bigendian else "<"
    wanted = {axis: _require(layout, axis, what) for axis in "xyz"}
    rgb_names: tuple[str, ...] = ()
    if rgb:
        packed = [n for n in PACKED_RGB if n in layout]
        if packed:
            offset, _ = _require(layout, packed[0], what)
            wanted["_rgb"] = (offset, np.dtype(np.uint32))
            rgb_names = ("_rgb",)
        elif all(c in layout for c in "rgb"):
            wanted.update({c: _require(layout, c, what) for c in "rgb"})
            rgb_names = tuple("rgb")
        else:
            raise MessageError(f"{what}: no colour field ('rgb', 'rgba' or 'r','g','b'); fields are {list(layout)}")
    for name in fields:
        wanted[name] = _require(layout, name, what)
    struct = np.dtype(
        {
            "names": list(wanted),
            "formats": [d.newbyteorder(order) for _, d in wanted.values()],
            "offsets": [o for o, _ in wanted.values()],
            "itemsize": int(msg.point_step),
        }
    )
    records = _rows(msg, what).view(struct).reshape(-1)

    xyz = np.empty((records.size, 3), dtype=dtype)
    for i, axis in enumerate("xyz"):
        xyz[:, i] = records[axis]
    valid = np.asarray(np.isfinite(xyz).all(axis=1))  # (N,) bool (asarray: for the type, no copy)
    dropped = int(records.size - np.count_nonzero(valid))
    keep = (lambda a: a[valid]) if dropped else (lambda a: a)
    colour = None
    if rgb_names == ("_rgb",):
        packed = keep(records["_rgb"]).astype(np.uint32)
        colour = np.stack([(packed >> 16) & 0xFF, (packed >> 8) & 0xFF, packed & 0xFF], axis=1).astype(np.uint8)
    elif rgb_names:
        colour = np.stack([keep(records[c]) for c in "rgb"], axis=1).astype(np.uint8)
    extra = {name: keep(records[name]).astype(wanted[name][1]) for name in fields}
    return Cloud(
        points=keep(xyz),
        rgb=colour,
        fields=extra,
        dropped=dropped,
        valid=valid,
        height=int(msg.height),
        width=int(msg.width),
        frame_id=str(msg.header.frame_id),
        stamp_ns=stamp_to_ns(msg.header.stamp),
    )


def cloud_to_points(msg, dtype=np.float64) -> np.ndarray:
    """PointCloud2 -> finite (N, 3) points."""
    return cloud_to_numpy(msg, dtype=dtype).points


def numpy_to_cloud(
    points: np.ndarray,
    frame_id: str = "",
    stamp_ns: int = 0,
    rgb: np.ndarray | None = None,
    fields: dict | None = None,
    dtype=np.float32,
    point_step: int | None = None,
    flavor: str = "rosbags",
):
    """(N, 3) or organized (H, W, 3) points -> PointCloud2.

    Layout: x, y, z as ``dtype`` at 0, s, 2s; then packed float32 ``rgb`` (from (N, 3) uint8) if given;
    then each extra field in ``fields`` (name -> (N,) array of a PointField datatype); ``point_step``
    larger than that pads each point with zeros.
    """
    points = np.asarray(points)
    organized = points.ndim == 3
    if points.shape[-1] != 3 or points.ndim not in (2, 3):
        raise MessageError(f"point cloud: expected (N, 3) or (H, W, 3) points, got shape {points.shape}")
    height, width = points.shape[:2] if organized else (1, points.shape[0])
    n = height * width
    coord = np.dtype(dtype)
    if coord not in (np.dtype(np.float32), np.dtype(np.float64)):
        raise MessageError(f"point cloud: coordinates must be float32 or float64, got {coord}")
    names, formats, offsets, columns = list("xyz"), [coord] * 3, [0, coord.itemsize, 2 * coord.itemsize], []
    end = 3 * coord.itemsize
    if rgb is not None:
        rgb = np.asarray(rgb, dtype=np.uint8).reshape(-1, 3)
        if len(rgb) != n:
            raise MessageError(f"point cloud: {len(rgb)} colours for {n} points")
        packed = (rgb[:, 0].astype(np.uint32) << 16) | (rgb[:, 1].astype(np.uint32) << 8) | rgb[:, 2]
        names.append("rgb")
        formats.append(np.dtype(np.float32))
        offsets.append(end)
        columns.append(packed.view(np.float32))
        end += 4
    for name, values in (fields or {}).items():
        values = np.asarray(values).reshape(-1)
        if values.dtype not in DATATYPE_OF or len(values) != n:
            raise MessageError(
                f"point cloud: field {name!r} must be {n} values of a PointField datatype, "
                f"got {len(values)} of {values.dtype}"
            )
        names.append(name)
        formats.append(values.dtype)
        offsets.append(end)
        columns.append(values)
        end += values.dtype.itemsize
    point_step = end if point_step is None else int(point_step)
    if point_step < end:
        raise MessageError(f"point cloud: point_step {point_step} is smaller than its fields ({end} bytes)")
    struct = np.dtype(
        {"names": names, "formats": [f.newbyteorder("<") for f in formats], "offsets": offsets, "itemsize": point_step}
    )
    records = np.zeros(n, dtype=struct)
    flat = points.reshape(n, 3)
    for i, axis in enumerate("xyz"):
        records[axis] = flat[:, i]
    for name, values in zip(names[3:], columns, strict=True):
        records[name] = values
    point_fields = [
        make(
            "sensor_msgs/msg/PointField", flavor, name=nm, offset=int(off), datatype=DATATYPE_OF[np.dtype(fmt)], count=1
        )
        for nm, fmt, off in zip(names, formats, offsets, strict=True)
    ]
    return make(
        "sensor_msgs/msg/PointCloud2",
        flavor,
        header=header(frame_id, stamp_ns, flavor),
        height=int(height),
        width=int(width),
        fields=point_fields,
        is_bigendian=False,
        point_step=int(point_step),
        row_step=int(point_step * width),
        data=bytes_field(records.view(np.uint8).reshape(-1), flavor),
        is_dense=bool(np.isfinite(flat).all()),
    )
