# tf2_msgs/TFMessage (ROS message, BSD licence), registered when the type store lacks it (ROS 1 Noetic's).
geometry_msgs/TransformStamped[] transforms
