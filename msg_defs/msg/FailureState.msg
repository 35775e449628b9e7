# The current failure set of all actuators (published transient-local on
# failures/state, so a late subscriber gets the latest set).
# `mode` entries use the FailureEvent.MODE_* constants.

std_msgs/Header header
uint64 step
string[] names
uint32[] groups           # actuator group index (Kamali: equal-control group; manipulators: arm)
uint8[] modes
float64[] values          # u_bar for failed actuators, k for loss of effectiveness, 0 otherwise
float64[] since           # simulated time the current mode took effect (0 for healthy from start)
