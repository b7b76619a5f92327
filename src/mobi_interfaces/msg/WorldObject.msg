# One node of the hierarchical map (paper Fig 3): lines -> walls, doors -> halls, rooms -> building.
# Recognised from sensor features (never from the simulator's world file); named from the
# a-priori plan when the geometry agrees (empty name: not joined to the plan).
uint8 KIND_LINE=1
uint8 KIND_WALL=2
uint8 KIND_DOOR=3
uint8 KIND_CORNER=4
uint8 KIND_HALL=5
uint8 KIND_ROOM=6
uint8 KIND_BUILDING=7

uint8 STATE_UNKNOWN=0      # doors: not sensed yet
uint8 STATE_OPEN=1         # doors: sonar echoes from beyond the door plane
uint8 STATE_CLOSED=2       # doors: sonar echoes from the door panel

uint32 id
uint8 kind
string name
string frame               # frame the geometry is expressed in
float64[] geometry         # flattened x0, y0, x1, y1, ... [m] (segment end points or polygon)
                           #   wall: its end points; door: centre, jamb 0, jamb 1, and the
                           #   point 1 m in through it (its normal, into the room);
                           #   hall: its centreline's end points
float64[] values           # kind-specific parameters (their covariance is `covariance`):
                           #   wall: [rho, alpha] of x cos(alpha) + y sin(alpha) = rho [m, rad]
                           #   door: [centre x, centre y, width]
                           #   hall: [width, direction, offset] (offset: the centreline's rho)
float64[] covariance       # row-major covariance of `values`
uint8 state
uint32[] parts             # ids of the points / objects it aggregates
uint32 parent              # id of the enclosing object (0: none)
