# What the controller reads at control step `step` (topic sensors/measured): the
# plant's signals after plant_sim's sensor layer (sensor faults, noise). plant/state
# keeps the true values. header.stamp is the simulated time t_k = step * dt.

std_msgs/Header header
uint64 step
float64[] x               # measured x_k (entries the sensor layer does not act on: true)
float64[] y               # measured y_k
float64[] y_dot           # measured y_dot_k (empty where the plant has none)
string sensed             # the field the sensor layer acts on: "x" or "y"
bool[] valid              # one per entry of the sensed field; false: no valid sample (a
                          # dropout), its value is NaN and the consumer holds its last valid one
uint8 status              # PlantState.STATUS_* of the plant at this step
