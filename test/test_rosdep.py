"""Every dependency key of package.xml resolves: a ROS package released in Jazzy, or a rosdep key with a
Debian and an Ubuntu package (entries vendored from ros/rosdistro in test/rosdistro_keys.yaml). A key that
rosdistro does not define would make `rosdep install --from-paths src` fail."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]
DEPEND_TAGS = ("depend", "exec_depend", "build_depend", "buildtool_depend", "test_depend", "build_export_depend")


def test_every_package_xml_key_resolves_in_rosdistro():
    vendored = yaml.safe_load((REPO / "test" / "rosdistro_keys.yaml").read_text())
    rosdep = vendored["rosdep_python_yaml"]["keys"]
    released = vendored["jazzy_distribution_yaml"]["packages"]
    keys = [e.text for e in ET.parse(REPO / "package.xml").getroot() if e.tag in DEPEND_TAGS]
    assert keys, "package.xml declares no dependencies"
    unresolved = [k for k in keys if k not in rosdep and k not in released]
    assert not unresolved, f"package.xml keys rosdistro does not define: {unresolved}"
    for key in keys:
        if key in rosdep:
            assert rosdep[key].get("debian") and rosdep[key].get("ubuntu"), f"{key}: no Debian / Ubuntu package"
    absent = set(vendored["rosdep_python_yaml"]["absent"])
    assert not absent & set(keys), f"package.xml uses keys rosdistro does not define: {sorted(absent & set(keys))}"
