# Every parameter of ca_i2p_localizer with its default (ca_i2p_core/localization/params.py holds the same values).
# Use: ca_i2p_localizer --ros-args --params-file config/localizer.yaml
/**:
  ros__parameters:
    # model checkpoint file; empty = the checkpoint shipped with the package
    checkpoint: ''
    # torch device for the model (cpu, cuda, cuda:1, ...)
    device: cpu
    # scan: one cloud per image, paired by stamp; map: one prior map, kept until a new one arrives
    cloud_mode: scan
    # raw: sensor_msgs/Image on 'image'; compressed: sensor_msgs/CompressedImage on 'image/compressed'
    image_transport: raw
    # QoS of image, camera_info and scan clouds: sensor (best effort) or reliable
    input_qos: sensor
    # largest stamp difference between an image and its camera_info / scan cloud
    sync_slop_s: 0.02
    # messages kept per input topic while waiting for partners
    sync_queue_size: 10
    # fewest PnP inliers for a pose to be published, above the registration's own floor (the checkpoint's
    # pnp.min_inliers, 40 in the shipped one); fewer -> no pose, state lost; 0 = that floor only
    min_inliers: 0
    # points handed to the model; 0 = the model's own point budget
    max_points: 0
    # scan clouds with more points are rejected with a warning
    max_cloud_points: 1000000
    # map mode: farthest map point kept in the frustum crop around the prior
    map_max_range_m: 6.0
    # map mode: the crop's frustum is widened by this fraction of the image size on every side, for the
    # prior's error
    map_frustum_margin: 0.25
    # after this many failures in a row the prior is dropped: matching runs without it and, in map mode,
    # the whole map (its global downsample) is searched; an odometry prior still gates the pose found
    map_global_after_failures: 3
    # use the prior pose (last pose, /initialpose) in matching: correspondences are gated around it and a pose
    # that disagrees with it is refused; false = every frame is registered globally (the prior only crops the map)
    prior_matching: true
    # without odometry: a last pose's position spread grows by this much per second until the next frame (m/s)
    prior_growth_m_s: 0.5
    # the same for its rotation (deg/s)
    prior_growth_deg_s: 30.0
    # when odom_frame -> the camera is on /tf: the prior for an image is the last pose moved by the odometry since
    # it, its spread grown by odom_alpha1..4 (amcl's model); a pose that disagrees with it is refused
    odometry_prior: true
    # odometry noise (amcl's alpha1): rotation variance per rad^2 of rotation
    odom_alpha1: 0.2
    # odometry noise (amcl's alpha2): rotation variance (rad^2) per m^2 of translation
    odom_alpha2: 0.2
    # odometry noise (amcl's alpha3): translation variance per m^2 of translation
    odom_alpha3: 0.2
    # odometry noise (amcl's alpha4): translation variance (m^2) per rad^2 of rotation
    odom_alpha4: 0.2
    # with an odometry prior: publish the fix fused with the odometry's prediction (a Kalman update, each weighted
    # by its covariance) instead of the raw fix; the next prior starts from the fused pose
    odometry_fusion: true
    # with an odometry prior: the least position error (one sigma per axis, m) a fix with a site's keyframe
    # matches is taken to have in the odometry gate and the fusion (PnP's own covariance says 1-15 mm; such fixes
    # are a median 4.7 cm off)
    keyframe_fix_sigma_m: 0.03
    # the same for its rotation (deg; such fixes: a median 1.1 deg off)
    keyframe_fix_sigma_deg: 1.0
    # the same for a fix from CA-I2P's matches alone (a plain cloud map: fixes a median 12 cm off)
    ca_i2p_fix_sigma_m: 0.08
    # the same for its rotation (deg; a median 2.0 deg off)
    ca_i2p_fix_sigma_deg: 1.5
    # a pose whose PnP inliers have a median reprojection error above this (pixels) is not published (the
    # inlier threshold is 8 px; right poses on the sample bags: 4.6-5.3 px); 0 = no check
    max_reprojection_error_px: 6.0
    # map mode: a map file (.pcd ascii / binary, .ply, .npy) or a site folder (ca-i2p map build: cloud and
    # keyframes) loaded at configure, in frame map_frame (empty: the site's frame, else 'map'); a map on 'points'
    # replaces it; empty = wait for the map on 'points'
    map_path: ''
    # site maps: fallback = the keyframe appearance matches alone, and only when they give no pose CA-I2P on the
    # keyframes' crop with them in one PnP; both = always the two together (about 2.5x the time); appearance =
    # the keyframe matches alone (CA-I2P never runs)
    site_sources: fallback
    # map mode: cell size of the map's spatial index (a frame's crop tests only the cells it can see)
    map_voxel_m: 0.5
    # map mode: finest grid of the map's downsample searched without a prior; coarsened in sqrt(2) steps
    # while it keeps at least the point budget
    map_global_voxel_m: 0.025
    # tracking: a pose farther from the last one than this speed allows (+ jump_margin_m) is not published,
    # state lost; 0 = no check
    max_speed_m_s: 3.0
    # tracking: the same for the rotation (+ jump_margin_deg); 0 = no check
    max_turn_rate_deg_s: 180.0
    # distance a pose may move beyond max_speed_m_s (registration noise)
    jump_margin_m: 0.15
    # rotation beyond max_turn_rate_deg_s allowed for registration noise
    jump_margin_deg: 10.0
    # smallest published variance of x, y, z (m^2)
    covariance_floor_position_m2: 0.0001
    # smallest published variance of roll, pitch, yaw (rad^2)
    covariance_floor_rotation_rad2: 0.0001
    # what goes on /tf: auto (map -> the root of the camera's TF tree, so no frame gets a second parent:
    # map_odom when that is odom_frame, map_base when base_frame, map -> e.g. camera_link above a driver's optical
    # frame, map_camera for a camera without TF), map_camera (map -> camera, for a bare camera), map_base (map ->
    # base; needs base -> camera), map_odom (REP-105 map -> odom, republished at tf_publish_rate; needs odom ->
    # base at the image stamp), none
    tf_mode: auto
    # map_odom: map -> odom is republished at this rate (Hz), as amcl does
    tf_publish_rate: 10.0
    # map_odom: the republished map -> odom is stamped this far in the future (amcl's transform_tolerance)
    transform_tolerance_s: 1.0
    # frame of published poses and TF; empty = the point cloud's frame_id; in scan mode another frame than the
    # scan's is reached through TF (map_frame -> the scan's frame at the image stamp)
    map_frame: ''
    # camera optical frame; empty = the image's frame_id
    camera_frame: ''
    # robot base frame (tf_mode map_base, map_odom and auto)
    base_frame: base_link
    # odometry frame (tf_mode map_odom and auto, odometry_prior)
    odom_frame: odom
    # the image is already rectified (image_rect): use camera_info's P as the intrinsics, no undistortion
    rectified: false
    # at activation, take initial_pose.* as the pose of base_frame in the map (amcl's set_initial_pose)
    set_initial_pose: false
    initial_pose:
      x: 0.0  # m, in the map frame
      y: 0.0
      z: 0.0
      yaw: 0.0  # rad, about the map's z axis
      sigma_xy: 0.5  # standard deviation of x and y (m), amcl's initial_cov_xx 0.25
      sigma_yaw: 0.2618  # standard deviation of yaw (rad), amcl's pi/12
    # how long to wait for a TF lookup at the image stamp
    tf_timeout_s: 0.2
    # how much TF history is kept
    tf_cache_s: 10.0
    # publish ~/debug/matches, the image with its correspondences drawn
    publish_debug_matches: false
    # publish ~/odometry (nav_msgs/Odometry of the camera, twist unknown)
    publish_odometry: false
    # publish ~/path (nav_msgs/Path of the localized camera poses, for RViz)
    publish_path: false
    # ~/path keeps the newest this many poses
    path_max_poses: 1000
    # period of /diagnostics
    diagnostics_period_s: 1.0
    # images stamped further ahead of the node's clock (sim time with use_sim_time) are refused
    max_future_stamp_s: 1.0
    # an image stamped this much before the previous one (a bag looped, a clock reset) clears the TF buffer
    # and the tracking state, as tf2 does on a time jump
    time_jump_back_s: 1.0
    # no image for this long (wall clock) while tracking: state lost, /diagnostics STALE; 0 = never
    input_timeout_s: 2.0
