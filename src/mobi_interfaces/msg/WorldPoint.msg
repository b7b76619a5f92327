# A located feature in the relational world model, expressed in its own frame.
uint8 SOURCE_STEREO=1
uint8 SOURCE_SONAR=2
uint8 SOURCE_BUMPER=3

uint32 id
string frame               # the frame F_i it is expressed in
uint8 source
Gaussian2 position
uint32 observations        # how many views were merged into it
float64 contrast           # edge characteristics used for correspondence
int8 polarity
