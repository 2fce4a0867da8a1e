# One Livox lidar frame as published by livox_ros_driver (xfer_format 1).
Header header        # stamp of the frame, frame_id of the lidar
uint64 timebase      # ns; time of the first point (offset_time counts from here)
uint32 point_num     # number of points in this frame
uint8 lidar_id       # device index on the hub
uint8[3] rsvd        # reserved
CustomPoint[] points
