"""Topic names of mobi_bumpers (relative; remap freely) and their QoS profiles."""
from mobi_common.node_util import RELIABLE_QOS, SENSOR_QOS

BUMPERS = "bumpers"                    # mobi_interfaces/BumperState, base_link (from the sim / robot)
CONTACTS = "bumpers/contacts"          # mobi_interfaces/ContactArray, base_link

BUMPERS_QOS = SENSOR_QOS               # a sensor stream as consumed: best effort (REP-2003)
CONTACTS_QOS = RELIABLE_QOS            # contacts are rare and each one matters to the world model
