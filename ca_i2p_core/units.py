"""Units shared by every layer (ROS stamps, bag timestamps and the localizer all count nanoseconds)."""

NS_PER_S = 1_000_000_000
