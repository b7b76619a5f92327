# One node of the hierarchical map (paper Fig 3): lines -> walls, doors -> halls, rooms -> building.
uint8 KIND_LINE=1
uint8 KIND_WALL=2
uint8 KIND_DOOR=3
uint8 KIND_CORNER=4
uint8 KIND_HALL=5
uint8 KIND_ROOM=6
uint8 KIND_BUILDING=7

uint32 id
uint8 kind
string name
string frame               # frame the geometry is expressed in
float64[] geometry         # flattened x0, y0, x1, y1, ... [m] (segment end points or polygon)
float64[] covariance       # row-major covariance of the object's parameters (kind-specific)
uint32[] parts             # ids of the points / objects it aggregates
uint32 parent              # id of the enclosing object (0: none)
