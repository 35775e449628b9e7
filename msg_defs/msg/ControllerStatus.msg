# Controller health and adaptation summary at control step `step`.

std_msgs/Header header
uint64 step
string controller         # controller kind (adaptive, frozen, fixed, computed_torque, ...)
float64[] e               # tracking error y - y_m (manipulators: object pose error)
float64 e_norm            # Euclidean norm of e
string[] estimate_names   # names of the estimate groups (theta_1, theta_2, ...)
float64[] estimate_norms  # Euclidean norm of each estimate group
bool adapting             # false once adaptation is frozen (baseline)

# Controller status codes (field `status`).
uint8 STATUS_OK=0
uint8 STATUS_BAD_INPUT=1  # an input message had the wrong length or a non-finite entry
uint8 status
string message            # why, when status is not STATUS_OK
# Appended (sensor layer): measured samples the controller replaced by the last valid
# one (sensors/measured entries marked invalid: dropouts), counted from the start.
uint32 held_samples
