# State of the twelve bumper tape switches, bumper_k counter-clockwise from the front (k = 0..11).
std_msgs/Header header   # frame_id: base_link
bool[12] pressed
