# A contact interpreted from the bumpers (paper section 4.2, Fig 5).
uint8 KIND_SINGLE=1        # one bumper: uniform along its length and depth
uint8 KIND_CORNER=2        # two adjacent bumpers: the corner between them
uint8 KIND_PLANAR=3        # three adjacent bumpers: a plane in the central bumper's direction

uint8 kind
Gaussian2 point            # contact point in header frame (base_link) [m]
float64 normal             # [rad] direction from the robot to the obstacle
float64 normal_sigma       # [rad] 1-sigma of that direction (pi when unknown)
uint8[] bumpers            # indices of the pressed bumpers
