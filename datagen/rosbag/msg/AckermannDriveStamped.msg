# ackermann_msgs/AckermannDriveStamped (ROS message, BSD licence), registered when the type store lacks it.
std_msgs/Header header
ackermann_msgs/AckermannDrive drive
