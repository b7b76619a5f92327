# The relational world model: frames linked by uncertain transforms, and what was seen from them.
std_msgs/Header header     # frame_id: map (F_0)
string[] frames
FrameTransform[] transforms
WorldPoint[] points
WorldObject[] objects
