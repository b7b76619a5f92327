# A batch of stamped transforms, as carried on /tf and /tf_static.
geometry_msgs/TransformStamped[] transforms
