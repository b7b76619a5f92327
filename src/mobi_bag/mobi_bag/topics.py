"""Topic and service names of mobi_bag (relative, except /clock)."""

#: Simulated time, published by the player with ``clock`` > 0.
CLOCK = "/clock"
#: Player control (std_srvs/Trigger), relative names.
PAUSE_SRV = "bag/pause"
RESUME_SRV = "bag/resume"
TOGGLE_SRV = "bag/toggle_pause"
STEP_SRV = "bag/step"
