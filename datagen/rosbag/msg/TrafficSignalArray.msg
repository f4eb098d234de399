# The traffic-light links near the ego at one instant (priboot's Frame radius, 60 m by default).
std_msgs/Header header
priboot_msgs/TrafficSignal[] signals
