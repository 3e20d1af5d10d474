"""launch/localizer.launch.py without a ROS install: launch and launch_ros are not on PyPI, so this test
stands them in with recording stubs (a part that cannot exist on this machine) and checks
what the file builds: every argument described, and lifecycle:=true autostart:=true emitting configure, then
activate once the node is inactive. A real `ros2 launch` reaching active needs a Jazzy install."""

from __future__ import annotations

import importlib.util
import sys
import types
from pathlib import Path

import pytest
from lifecycle_msgs.msg import Transition

LAUNCH_FILE = Path(__file__).resolve().parents[1] / "launch" / "localizer.launch.py"


class _Recorded:
    """Any launch class: remembers its arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


def _stub_modules(monkeypatch) -> None:
    def module(name: str, **members):
        m = types.ModuleType(name)
        m.__dict__.update(members)
        monkeypatch.setitem(sys.modules, name, m)

    classes = {n: type(n, (_Recorded,), {}) for n in ("DeclareLaunchArgument", "OpaqueFunction", "EmitEvent")}
    classes |= {n: type(n, (_Recorded,), {}) for n in ("SetEnvironmentVariable", "RegisterEventHandler")}

    class LaunchConfiguration(_Recorded):
        def perform(self, context):
            return context.get(self.args[0], "")

    module("ament_index_python", packages=None)
    module("ament_index_python.packages", get_package_share_directory=lambda name: f"/share/{name}")
    module("launch", LaunchDescription=lambda entities: entities)
    module("launch.actions", **classes)
    module("launch.substitutions", LaunchConfiguration=LaunchConfiguration)
    module("launch.events", matches_action=lambda action: ("matches", action))
    module("launch_ros")
    module(
        "launch_ros.actions", LifecycleNode=type("LifecycleNode", (_Recorded,), {}), Node=type("Node", (_Recorded,), {})
    )
    module("launch_ros.event_handlers", OnStateTransition=type("OnStateTransition", (_Recorded,), {}))
    module("launch_ros.events")
    module("launch_ros.events.lifecycle", ChangeState=type("ChangeState", (_Recorded,), {}))


@pytest.fixture
def launch(monkeypatch):
    _stub_modules(monkeypatch)
    spec = importlib.util.spec_from_file_location("localizer_launch", LAUNCH_FILE)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.generate_launch_description()


def _node_actions(entities, **context):
    node_function = [e for e in entities if type(e).__name__ == "OpaqueFunction"][-1].kwargs["function"]
    return node_function({"params_file": "p.yaml", "use_sim_time": "false"} | context)


def test_every_launch_argument_is_described(launch):
    args = [e for e in launch if type(e).__name__ == "DeclareLaunchArgument"]
    names = {a.args[0] for a in args}
    assert {"params_file", "namespace", "lifecycle", "autostart", "use_sim_time", "fastdds_profile"} <= names
    assert all(a.kwargs.get("description") for a in args), [a.args[0] for a in args if not a.kwargs.get("description")]


def test_autostart_configures_then_activates_once_inactive(launch):
    node, handler, configure = _node_actions(launch, lifecycle="true", autostart="true")
    assert type(node).__name__ == "LifecycleNode" and node.kwargs["arguments"] == ["--lifecycle"]
    assert configure.kwargs["event"].kwargs["transition_id"] == Transition.TRANSITION_CONFIGURE
    on_inactive = handler.args[0]
    assert on_inactive.kwargs["target_lifecycle_node"] is node and on_inactive.kwargs["goal_state"] == "inactive"
    (activate,) = on_inactive.kwargs["entities"]
    assert activate.kwargs["event"].kwargs["transition_id"] == Transition.TRANSITION_ACTIVATE
    assert activate.kwargs["event"].kwargs["lifecycle_node_matcher"] == ("matches", node)
    # without autostart the managed node waits for a lifecycle manager; without lifecycle it is a plain node
    assert [type(a).__name__ for a in _node_actions(launch, lifecycle="true")] == ["LifecycleNode"]
    assert [type(a).__name__ for a in _node_actions(launch, lifecycle="false", autostart="true")] == ["Node"]
