# Reference input and reference-model output at control step `step`.
# header.stamp is the simulated time t_k = step * dt.

std_msgs/Header header
uint64 step
float64[] r               # reference input r(t_k)
float64[] y_m             # reference-model output y_m(t_k) (the trajectory the plant output tracks)
float64[] y_m_dot         # first derivative of y_m where the model gives it; empty otherwise
float64[] y_m_ddot        # second derivative of y_m where the model gives it; empty otherwise
