"""Parameters of a real node over DDS: every number's range in its descriptor (`ros2 param describe`), bad values
at startup named without a traceback, out-of-range and non-finite values refused at runtime, an int given for a
double taken as that double."""

from __future__ import annotations

import pytest
from _dds import NodeProcess, Peer, new_domain, wait_until

NODE = "/ca_i2p_localizer"


def _call(peer, node, client, request):
    wait_until(client.service_is_ready, 60, f"the service {client.srv_name}", peer.spin, node.proc)
    future = client.call_async(request)
    wait_until(future.done, 30, f"the reply of {client.srv_name}", peer.spin, node.proc)
    return future.result()


@pytest.mark.parametrize(
    "name, value, message",
    [
        ("min_inliers", "abc", "parameter min_inliers: expected a int, got 'abc' (str)"),
        ("initial_pose.x", "1.0e200", "parameter initial_pose.x: "),
        ("initial_pose.sigma_yaw", "1.0e200", "parameter initial_pose.sigma_yaw: "),
        ("prior_growth_m_s", ".inf", "parameter prior_growth_m_s: "),
    ],
)
def test_a_bad_value_at_startup_is_named_and_the_node_exits_without_a_traceback(tmp_path, name, value, message):
    node = NodeProcess(new_domain(), {name: value, "set_initial_pose": "true"}, log_dir=tmp_path)
    assert node.proc.wait(timeout=120) == 1
    log = node.log()
    assert "configure failed" in log and message in log and "Traceback" not in log, log[-3000:]


def test_ranges_are_described_and_enforced_at_runtime(tmp_path):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParameters

    domain = new_domain()
    node = NodeProcess(domain, {"cloud_mode": "map", "initial_pose.x": 1}, log_dir=tmp_path)  # an int for a double
    peer = Peer(domain, "ca_i2p_parameters_test")
    try:
        describe = peer.node.create_client(DescribeParameters, f"{NODE}/describe_parameters")
        found = _call(peer, node, describe, DescribeParameters.Request(names=["prior_growth_m_s", "min_inliers"]))
        growth, inliers = found.descriptors
        assert (growth.floating_point_range[0].from_value, growth.floating_point_range[0].to_value) == (0.0, 1000.0)
        assert (inliers.integer_range[0].from_value, inliers.integer_range[0].to_value) == (0, 1_000_000)
        assert growth.additional_constraints == ">= 0 and <= 1000"
        set_ = peer.node.create_client(SetParameters, f"{NODE}/set_parameters")

        def set_one(name, v):
            return _call(peer, node, set_, SetParameters.Request(parameters=[Parameter(name=name, value=v)])).results[0]

        def double(x):
            return ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=x)

        for bad in (float("inf"), 1e308, float("nan"), -1.0):
            result = set_one("prior_growth_m_s", double(bad))
            assert not result.successful and result.reason, (bad, result)
        floor = set_one("covariance_floor_position_m2", double(1e308))
        assert not floor.successful
        two = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=2)
        assert set_one("prior_growth_m_s", two).successful
        text = set_one("min_inliers", ParameterValue(type=ParameterType.PARAMETER_STRING, string_value="abc"))
        assert not text.successful and "min_inliers: expected a int" in text.reason, text
        get = peer.node.create_client(GetParameters, f"{NODE}/get_parameters")
        values = _call(peer, node, get, GetParameters.Request(names=["prior_growth_m_s", "initial_pose.x"])).values
        assert values[0].integer_value == 2 and values[1].integer_value == 1
        assert node.proc.poll() is None  # alive through all of it
    finally:
        peer.close()
        assert node.stop() == 0, node.log()[-3000:]
