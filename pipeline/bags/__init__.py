"""Reading and writing TIERS bags (ROS1 .bag, ROS2 .db3/.mcap) in the real drivers' layouts."""
