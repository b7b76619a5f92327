# Latched emergency-stop state of the onboard base (published transient local).
uint8 REASON_NONE=0
uint8 REASON_BUMPER=1      # an unexpected bumper press (a crash)
uint8 REASON_WATCHDOG=2    # the offboard link fell silent
uint8 REASON_MANUAL=3      # requested by an operator
uint8 REASON_HARD_CONTACT=4  # contact harder than a guarded creep allows

std_msgs/Header header
bool active
uint8 reason
string reason_text
bool[12] bumpers           # bumpers pressed when the stop latched
