# One traffic-light link (a movement through a signalised junction) and its state.
# Published by priboot on /signals inside priboot_msgs/TrafficSignalArray.

uint8 UNKNOWN=0
uint8 RED=1
uint8 RED_YELLOW=2
uint8 YELLOW=3
uint8 GREEN_PRIORITY=4
uint8 GREEN_YIELD=5
uint8 GREEN_STOP=6
uint8 OFF_BLINKING=7
uint8 OFF=8

string tls_id                        # SUMO traffic-light id
int32 link_index                     # SUMO link index within that light
uint8 state                          # one of the constants above (SUMO r u y G g s o O)
string from_lane                     # SUMO lane the movement leaves from
string to_lane                       # SUMO lane the movement enters
geometry_msgs/Point stop_line_start  # the stop line across from_lane, in the map frame (m)
geometry_msgs/Point stop_line_end
