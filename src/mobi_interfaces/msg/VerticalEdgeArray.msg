std_msgs/Header header     # stamp of the image pair; frame_id base_link
float64 pan                # [rad] head pan at the pair
float64 tilt               # [rad] head tilt at the pair
VerticalEdge[] edges
