# One estimation frame's counts from the robot's three optical mice, raw as the mice
# reported them (evdev REL_X and REL_Y; REL_Y grows towards the user on a desk mouse),
# each report's counts spread over its poll window and split at the frame's edges.
std_msgs/Header header  # stamp: the frame's end; frame_id: the robot's base frame
float64 period          # the frame's length, s
float64[3] dx           # counts along REL_X of sensors 1, 2, 3
float64[3] dy           # counts along REL_Y of sensors 1, 2, 3
bool[3] present         # each mouse connected over the frame
uint32[3] reports       # reports of each mouse within the frame
