"""ament_python package: installs the ament index marker, package.xml, config and launch files."""

from glob import glob

from setuptools import find_packages, setup

PACKAGE = "ca_i2p_ros"

setup(
    name=PACKAGE,
    version="0.1.0",
    packages=find_packages(include=["ca_i2p_core*", "msg_tools*", "ca_i2p_ros*", "ca_i2p", "ca_i2p.*"]),
    package_data={
        "ca_i2p_core": [
            "checkpoints/*.pt",
            "checkpoints/*.md",
            "bench_pairs/*.md",
            "bench_pairs/metadata/*",
            "bench_pairs/data/*/*.txt",
            "bench_pairs/data/*/*/*",
        ]
    },
    data_files=[
        ("share/ament_index/resource_index/packages", [f"resource/{PACKAGE}"]),
        (f"share/{PACKAGE}", ["package.xml"]),
        (f"share/{PACKAGE}/config", glob("config/*")),
        (f"share/{PACKAGE}/launch", glob("launch/*.py")),
    ],
    python_requires=">=3.10",
    install_requires=[  # what the code imports at run time (test/test_architecture.py checks it)
        "numpy",
        "scipy",
        "torch==2.13.0",  # pinned: an unpinned torch pulls a multi-GB CUDA build
        "tqdm",
        "opencv-python-headless",
        "matplotlib",
        "scikit-learn",
        "PyYAML",
        "rosbags",
        "zstandard",
    ],
    zip_safe=False,
    maintainer="ca-i2p-ros developers",
    maintainer_email="ca-i2p-ros@users.noreply.github.com",
    description="CA-I2P image-to-point-cloud registration: library, ROS 2 localization node, bag tools",
    license="Apache-2.0",
    entry_points={
        "console_scripts": [
            "ca-i2p = ca_i2p.cli:main",
            "ca_i2p_localizer = ca_i2p_ros.localizer:main",
        ],
    },
)
