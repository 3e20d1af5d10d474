"""The package as a ROS 2 user builds it: `colcon build` in a fresh workspace puts the executables where
`ros2 run` / `ros2 launch` look (lib/ca_i2p_ros), package.xml, launch/ and config/ under share/, and the
installed executable starts on DDS and serves its parameters."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from _dds import REPO, NodeProcess, Peer, new_domain, wait_until

PACKAGE = "ca_i2p_ros"


@pytest.fixture(scope="module")
def install(tmp_path_factory) -> Path:
    ws = tmp_path_factory.mktemp("colcon_ws")
    src = ws / "src" / PACKAGE
    src.mkdir(parents=True)
    files = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard"], cwd=REPO, capture_output=True, text=True, check=True
    ).stdout.split()
    for name in files:
        if name.split("/")[0] in ("test", "docs", "tools", "bags") or not (REPO / name).is_file():
            continue
        (src / name).parent.mkdir(parents=True, exist_ok=True)
        (src / name).write_bytes((REPO / name).read_bytes())
    colcon = Path(sys.executable).parent / "colcon"
    run = subprocess.run(
        [str(colcon), "build", "--base-paths", "src", "--build-base", "build", "--install-base", "install"],
        cwd=ws,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0, run.stdout[-3000:] + run.stderr[-3000:]
    return ws / "install" / PACKAGE


def test_colcon_install_layout(install):
    for exe in ("ca_i2p_localizer", "ca-i2p"):
        assert os.access(install / "lib" / PACKAGE / exe, os.X_OK), f"lib/{PACKAGE}/{exe} missing: ros2 run needs it"
    share = install / "share" / PACKAGE
    assert (share / "package.xml").is_file()
    assert (share / "launch" / "localizer.launch.py").is_file()
    assert {"localizer.yaml", "fastdds_profile.xml"} <= {p.name for p in (share / "config").iterdir()}
    assert (install / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE).is_file()
    site = install / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    assert (site / "ca_i2p_core" / "checkpoints" / "ca_i2p_compact_m8.pt").is_file()  # the default weights


def _call(peer, node, client, request):
    wait_until(client.service_is_ready, 60, f"the service {client.srv_name}", peer.spin, node.proc)
    future = client.call_async(request)
    wait_until(future.done, 30, f"the reply of {client.srv_name}", peer.spin, node.proc)
    return future.result()


def test_installed_executable_starts_and_serves_its_parameters(install):
    """... and `ros2 param set` either works (runtime parameters) or is refused (read-only ones)."""
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters, SetParameters

    site = next((install / "lib").glob("python*/site-packages"))
    env = {
        "PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")]),
        "AMENT_PREFIX_PATH": str(install),
    }
    # the installed copy is what runs, not this source tree
    where = subprocess.run(
        [sys.executable, "-c", "import ca_i2p_ros; print(ca_i2p_ros.__file__)"],
        env=os.environ | env,
        cwd=install,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert where.startswith(str(site)), where
    domain = new_domain()
    node = NodeProcess(
        domain,
        {"cloud_mode": "map", "min_inliers": 55},
        extra_env=env,
        executable=[str(install / "lib" / PACKAGE / "ca_i2p_localizer")],
    )
    peer = Peer(domain, "ca_i2p_colcon_test")
    try:
        get = peer.node.create_client(GetParameters, "/ca_i2p_localizer/get_parameters")
        values = _call(peer, node, get, GetParameters.Request(names=["cloud_mode", "min_inliers", "tf_mode"])).values
        assert [values[0].string_value, values[1].integer_value] == ["map", 55]
        assert values[2].string_value == "auto"  # a default from the installed params module
        set_ = peer.node.create_client(SetParameters, "/ca_i2p_localizer/set_parameters")

        def set_one(name, value):
            v = (
                ParameterValue(type=ParameterType.PARAMETER_STRING, string_value=value)
                if isinstance(value, str)
                else (ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=value))
            )
            return _call(peer, node, set_, SetParameters.Request(parameters=[Parameter(name=name, value=v)])).results[0]

        refused = set_one("cloud_mode", "scan")  # read at configure: read-only
        assert not refused.successful and "read-only" in refused.reason, refused
        invalid = set_one("min_inliers", -3)  # a runtime parameter, but not a valid value
        assert not invalid.successful and "min_inliers out of range" in invalid.reason, invalid  # the descriptor range
        assert set_one("min_inliers", 70).successful
        values = _call(peer, node, get, GetParameters.Request(names=["cloud_mode", "min_inliers"])).values
        assert [values[0].string_value, values[1].integer_value] == ["map", 70]
    finally:
        peer.close()
        assert node.stop() == 0, node.log()[-3000:]
