# ackermann_msgs/AckermannDrive (ROS message, BSD licence), registered when the type store lacks it.
float32 steering_angle
float32 steering_angle_velocity
float32 speed
float32 acceleration
float32 jerk
