"""A workaround for rclpy's lifecycle service: an invalid transition requested by id makes ~/change_state
raise out of the executor and end the process (ros2/rclpy#1209, in the pinned 7.1.6); by label it answers
false. ``answer_invalid_transitions`` makes it answer false by id too."""

from __future__ import annotations

from collections.abc import Callable

from rclpy.impl.implementation_singleton import rclpy_implementation
from rclpy.lifecycle import LifecycleNode

RCLError = rclpy_implementation.RCLError


def answer_invalid_transitions(node: LifecycleNode, warn: Callable[[str, str], None]) -> None:
    """Wrap the node's ~/change_state callback: a transition rcl refuses is answered false (and ``warn``ed).
    It is refused before any transition callback runs, so the state is unchanged."""
    service = node._service_change_state
    handle = service.callback

    def guarded(request, response):
        try:
            return handle(request, response)
        except RCLError as err:
            warn("change_state", f"~/change_state: transition id {request.transition.id} refused: {err}")
            response.success = False
            return response

    service.callback = guarded
