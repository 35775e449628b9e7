# State of the simulated plant at control step `step`.
# header.stamp is the simulated time t_k = step * dt (never a wall clock).

# Run status codes (field `status`).
uint8 STATUS_RUNNING=0    # nominal
uint8 STATUS_DIVERGED=1   # state non-finite or beyond the configured bound; the run ends
uint8 STATUS_FINISHED=2   # the configured duration is reached; the run ends
uint8 STATUS_ERROR=3      # the run ended for another reason (bad input, no command; see /diagnostics)

std_msgs/Header header
uint64 step               # k, the control step this state belongs to
float64[] x               # plant state x_k (Kamali: x in R^n; manipulators: [q; q_dot] of all arms)
float64[] y               # measured output y_k (Kamali: y = C x; manipulators: object pose x_c)
float64[] y_dot           # output rate where the plant has one (manipulators: x_c_dot); empty otherwise
uint8 status
