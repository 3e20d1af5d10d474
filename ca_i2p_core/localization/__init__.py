"""Localization without ROS: what the node and the bag replay share.

``frame`` (one synchronized camera frame and its checks), ``localizer_core`` (tracking state, priors, the
map, one frame in and one outcome out), ``params`` (the node's parameters, typed and ranged), ``map_index``
and ``map_crop`` (map files and the per-frame crop), ``covariance`` and ``odometry`` (how uncertain a pose
and a prior are), ``tf_buffer`` and ``stamp_sync`` (transforms and pairing messages by stamp),
``initial_pose`` (a planar /initialpose or the initial_pose.* parameters as a camera prior), ``scoring``
(a replay's results against ground truth) and ``site_status`` (what a site map did for the last frame).
What the node needs besides, without ROS: ``node_diagnostics`` (counters, rates and the /diagnostics
key/values), ``tf_policy`` (which transform goes on /tf, the base and odometry lookups), ``work_queue``
(newest-only queues and worker threads), ``warn_throttle`` and ``stamp_checks`` (stamps that cannot be
capture times, time jumps).
"""
