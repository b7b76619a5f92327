# A vertical edge located by stereo (paper section 4.4, Appendix A, SCIENCE.md section 7).
float64 x                  # [m] in header frame (base_link)
float64 y                  # [m]
float64[4] covariance      # row-major 2x2 [m^2], from image noise and the head's angular noise
float64 column_left        # [px] sub-pixel column in the left image
float64 column_right       # [px] sub-pixel column in the right image
float64 sigma_px           # [px] image-edge standard deviation used
float64 contrast           # grey-level step across the edge
float64 grey_left          # mean grey level left of the edge (left image)
float64 grey_right         # mean grey level right of the edge
int8 polarity              # +1 dark-to-bright left to right, -1 bright-to-dark
float64 row_top            # [px] vertical extent of the supporting run
float64 row_bottom         # [px]
