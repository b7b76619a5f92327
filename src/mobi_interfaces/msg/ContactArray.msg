std_msgs/Header header     # frame_id: base_link
Contact[] contacts
uint8[] ambiguous_bumpers  # pressed bumpers no one-object rule explains (nothing is inferred from them)
