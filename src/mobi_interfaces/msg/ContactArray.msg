std_msgs/Header header     # frame_id: base_link
Contact[] contacts
