"""The import graph: imports run one way (ops below model and matching, inference never reaching into
training, the library never importing ROS, the packages stacked ca_i2p_core < msg_tools < ca_i2p_ros <
ca_i2p), there is no cycle, and every module of the ROS package needs rclpy. Read from the source with
``ast``, lazy (function-level) imports and modules named in strings (importlib dispatch) included."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
from import_graph import MODULES, RANK, graph, imports, stage  # noqa: E402  (tools/ is not a package)

GRAPH = graph()
FORBIDDEN = {
    ("model", "matching"),
    ("matching", "model"),
    ("model", "data"),
    ("matching", "data"),
    ("registrar", "training"),
    ("localization", "training"),
    ("ops", "model"),
}
ROS_ROOTS = {
    "rclpy",
    "rosgraph_msgs",
    "sensor_msgs",
    "geometry_msgs",
    "std_msgs",
    "nav_msgs",
    "diagnostic_msgs",
    "std_srvs",
    "tf2_msgs",
    "rcl_interfaces",
}


def test_no_import_cycle():
    """Depth-first search over the repository's own modules; a back edge is a cycle, reported as a path."""
    state, stack = {}, []

    def visit(m):
        state[m] = "open"
        stack.append(m)
        for n in sorted(GRAPH[m]):
            if state.get(n) == "open":
                cycle = stack[stack.index(n) :] + [n]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if n not in state:
                visit(n)
        stack.pop()
        state[m] = "done"

    for m in sorted(GRAPH):
        if m not in state:
            visit(m)


def test_library_imports_run_one_way():
    wrong = []
    for m, targets in GRAPH.items():
        if not m.startswith("ca_i2p_core."):
            continue
        for t in targets:
            if t == "ca_i2p_core":
                continue
            if not t.startswith("ca_i2p_core."):
                wrong.append(f"{m} -> {t} (the library imports none of msg_tools, ca_i2p_ros, ca_i2p)")
                continue
            a, b = stage(m), stage(t)
            if a == b:
                continue
            if RANK[b] > RANK[a] or (a, b) in FORBIDDEN:
                wrong.append(f"{m} -> {t} ({a} may not import {b})")
    assert not wrong, "imports that run back up:\n" + "\n".join(sorted(wrong))


# the packages bottom to top: a module imports only its own package and those below it
PACKAGE_ORDER = ("ca_i2p_core", "msg_tools", "ca_i2p_ros", "ca_i2p")
# what message conversion may take from the library: no localization, model or registration
MSG_TOOLS_USES = {"config", "geometry", "units", "data", "ca_i2p_core.cli.numbers"}


def test_packages_import_only_downwards():
    level = {p: i for i, p in enumerate(PACKAGE_ORDER)}
    wrong = [
        f"{m} -> {t}"
        for m, targets in GRAPH.items()
        for t in targets
        if level[t.split(".")[0]] > level[m.split(".")[0]]
    ]
    assert not wrong, "imports that run up the package stack:\n" + "\n".join(sorted(wrong))


def test_dynamic_imports_are_edges():
    """The ``ca-i2p`` dispatcher names its subcommand modules in strings; the graph must see them, or an
    upward importlib edge would pass unnoticed."""
    assert {"ca_i2p.replay", "msg_tools.cli", "ca_i2p_core.cli.train"} <= GRAPH["ca_i2p.cli"]
    assert {"ca_i2p_ros.bench_load", "msg_tools.benchmark"} <= GRAPH["ca_i2p.bench"]


def test_message_conversion_needs_nothing_of_the_localizer():
    wrong = [
        f"{m} -> {t}"
        for m, targets in GRAPH.items()
        if m.startswith("msg_tools")
        for t in targets
        if t.startswith("ca_i2p_core.") and stage(t) not in MSG_TOOLS_USES and t not in MSG_TOOLS_USES
    ]
    assert not wrong, "msg_tools reaching above the library's data layer:\n" + "\n".join(sorted(wrong))


def test_every_stage_has_a_rank():
    assert {stage(m) for m in MODULES if m.startswith("ca_i2p_core.")} <= set(RANK)


def test_library_and_msg_tools_never_import_ros():
    """The library never does; msg_tools not at import time (it builds rclpy's classes, and its benchmark
    times rclpy's serializer, only when asked)."""
    for m in MODULES:
        if m.startswith(("ca_i2p_core", "msg_tools")):
            imported = imports(m, top_level_only=m.startswith("msg_tools"))
            ros = {i for i in imported if i.split(".")[0] in ROS_ROOTS | {"ca_i2p_ros", "ca_i2p"}}
            assert not ros, f"{m} imports {sorted(ros)}"


def test_every_ros_package_module_needs_rclpy():
    """ROS-free logic belongs in ca_i2p_core.localization; ca_i2p_ros keeps only what talks to rclpy."""
    for m in MODULES:
        if m.startswith("ca_i2p_ros.") and MODULES[m].read_text().strip():
            roots = {i.split(".")[0] for i in imports(m)}
            assert roots & ROS_ROOTS, f"{m} imports nothing of ROS: move it into ca_i2p_core.localization"


# import name -> (pip distribution in setup.py, rosdep key in package.xml or None when it comes from pip)
THIRD_PARTY = {
    "numpy": ("numpy", "python3-numpy"),
    "scipy": ("scipy", "python3-scipy"),
    "torch": ("torch", None),
    "tqdm": ("tqdm", "python3-tqdm"),
    "cv2": ("opencv-python-headless", "python3-opencv"),
    "matplotlib": ("matplotlib", "python3-matplotlib"),
    "sklearn": ("scikit-learn", "python3-sklearn"),
    "rosbags": ("rosbags", None),  # rosdistro has no key for rosbags or zstandard (test_rosdep.py)
    "zstandard": ("zstandard", None),
    "yaml": ("PyYAML", "python3-yaml"),
}


def test_every_run_time_import_is_declared():
    """What the shipped packages import is in setup.py's install_requires (pip) and package.xml (rosdep)."""
    import re
    import xml.etree.ElementTree as ET

    root = Path(__file__).resolve().parents[1]
    setup = root.joinpath("setup.py").read_text()
    block = setup.split("install_requires=[")[1].split("]")[0]
    requires = set(re.findall(r'^\s+"([A-Za-z0-9_.-]+)[=<>"]', block, re.M))
    depends = {e.text for e in ET.parse(root / "package.xml").getroot() if e.tag in ("exec_depend", "depend")}
    roots = {i.split(".")[0] for m in MODULES for i in imports(m)}
    roots -= set(sys.stdlib_module_names) | set(PACKAGE_ORDER)
    ros = roots & ROS_ROOTS
    assert ros <= depends, f"ROS packages imported but not exec_depend in package.xml: {sorted(ros - depends)}"
    unknown = roots - ROS_ROOTS - set(THIRD_PARTY)
    assert not unknown, f"imports with no entry in THIRD_PARTY (add the pip name and rosdep key): {sorted(unknown)}"
    for name in roots - ROS_ROOTS:
        pip_name, key = THIRD_PARTY[name]
        assert pip_name in requires, f"{name} is imported but {pip_name} is not in setup.py install_requires"
        assert key is None or key in depends, f"{name} is imported but {key} is not an exec_depend in package.xml"
    imported = {THIRD_PARTY[name][0] for name in roots - ROS_ROOTS}
    assert requires <= imported, f"install_requires that no shipped module imports: {sorted(requires - imported)}"
