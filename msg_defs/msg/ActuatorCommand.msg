# One entry per actuator (N entries, in the order of `names`).
# On actuators/command: the controller's commanded v_k.
# On actuators/applied: the applied u_k after the actuator law (failures, limits).
# header.stamp is the stamp of the plant state the command was computed from.

std_msgs/Header header
uint64 step
string[] names
float64[] effort
