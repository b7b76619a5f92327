# A body velocity command with command authority (docs/authority.md): on cmd_vel/authorized.
# The base moves on it only when `mac` = HMAC-SHA256(run key, "twist", commander, counter, the field
# values of `twist` as mobi_common.authority.canonical encodes them) and `counter` exceeds the last
# one it accepted from `commander`.
geometry_msgs/TwistStamped twist
string commander            # who sends it (planner, teleop, ...)
uint64 counter              # grows with every command of this commander (replays are refused)
uint8[] mac                 # 32 bytes
