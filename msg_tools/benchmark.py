"""Conversion speed table: ``ca-i2p bench messages [--points 300000] [--repeat 20]``.

Times numpy -> message and message -> numpy for a PointCloud2 (xyz float32 + packed rgb), an rgb8
Image and a 16UC1 depth Image, in both message flavours (rclpy only when it imports), and the CDR
(de)serialization of the cloud. Reports the median of ``--repeat`` runs after one warm-up.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from ca_i2p_core.cli.numbers import positive_int
from msg_tools.images import image_to_numpy, numpy_to_image
from msg_tools.pointcloud import cloud_to_numpy, numpy_to_cloud
from msg_tools.typestore import deserialize, msgtype_of, serialize


def median_ms(fn, repeat: int) -> float:
    fn()
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1000.0 * float(np.median(times))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--points", type=positive_int, default=300_000)
    parser.add_argument("--repeat", type=positive_int, default=20)


def run(args: argparse.Namespace) -> int:
    rng = np.random.default_rng(0)
    points = rng.uniform(-5, 5, (args.points, 3)).astype(np.float32)
    rgb = rng.integers(0, 256, (args.points, 3), dtype=np.uint8)
    image = rng.integers(0, 256, (480, 640, 3), dtype=np.uint8)
    depth = rng.integers(0, 6000, (480, 640), dtype=np.uint16)

    flavors = ["rosbags"]
    try:
        import rclpy.serialization  # noqa: F401  (only inside the ROS venv)

        flavors.append("rclpy")
    except ImportError:
        pass
    rows = []
    for flavor in flavors:
        cloud = numpy_to_cloud(points, "map", 0, rgb=rgb, flavor=flavor)
        rows.append(
            (
                f"PointCloud2 xyz {args.points} -> msg",
                flavor,
                median_ms(lambda flavor=flavor: numpy_to_cloud(points, "map", 0, flavor=flavor), args.repeat),
            )
        )
        rows.append(
            (
                f"PointCloud2 xyz+rgb {args.points} -> msg",
                flavor,
                median_ms(lambda flavor=flavor: numpy_to_cloud(points, "map", 0, rgb=rgb, flavor=flavor), args.repeat),
            )
        )
        rows.append(
            (
                f"PointCloud2 msg -> xyz {args.points}",
                flavor,
                median_ms(lambda cloud=cloud: cloud_to_numpy(cloud), args.repeat),
            )
        )
        rows.append(
            (
                f"PointCloud2 msg -> xyz+rgb {args.points}",
                flavor,
                median_ms(lambda cloud=cloud: cloud_to_numpy(cloud, rgb=True), args.repeat),
            )
        )
        img = numpy_to_image(image, "rgb8", "cam", 0, flavor=flavor)
        rows.append(
            (
                "Image rgb8 640x480 -> msg",
                flavor,
                median_ms(lambda flavor=flavor: numpy_to_image(image, "rgb8", "cam", 0, flavor=flavor), args.repeat),
            )
        )
        rows.append(
            ("Image rgb8 640x480 msg -> numpy", flavor, median_ms(lambda img=img: image_to_numpy(img), args.repeat))
        )
        dimg = numpy_to_image(depth, "16UC1", "cam", 0, flavor=flavor)
        rows.append(
            ("Image 16UC1 640x480 msg -> numpy", flavor, median_ms(lambda dimg=dimg: image_to_numpy(dimg), args.repeat))
        )
        cdr = bytes(serialize(cloud))
        rows.append(
            (
                f"PointCloud2 xyz+rgb {args.points} serialize CDR",
                flavor,
                median_ms(lambda cloud=cloud: serialize(cloud), args.repeat),
            )
        )
        if flavor == "rosbags":
            rows.append(
                (
                    f"PointCloud2 xyz+rgb {args.points} deserialize CDR",
                    flavor,
                    median_ms(lambda cdr=cdr, cloud=cloud: deserialize(cdr, msgtype_of(cloud)), args.repeat),
                )
            )
    width = max(len(r[0]) for r in rows)
    print(f"{'conversion':<{width}}  {'flavour':<8}  median ms")
    for name, flavor, ms in rows:
        print(f"{name:<{width}}  {flavor:<8}  {ms:9.2f}")
    return 0
