# A change of one actuator's or sensor's failure mode, as applied by the failure
# injector (actuators) or by plant_sim's sensor layer (sensors, field `target`).
#
# Actuator law (per actuator j):
#   u_j = sigma_j * u_bar_j + (1 - sigma_j) * k_j * v_j, clipped to the limits.
# Mode constants (field `mode`):
uint8 MODE_HEALTHY=0                # sigma = 0, k = 1 (also: a repair)
uint8 MODE_STUCK=1                  # sigma = 1, u_bar = value
uint8 MODE_LOCK_IN_PLACE=2          # sigma = 1, u_bar = the applied value at failure time
uint8 MODE_FLOAT=3                  # sigma = 1, u_bar = 0
uint8 MODE_HARD_OVER=4              # sigma = 1, u_bar = upper limit if value >= 0 else lower limit
uint8 MODE_LOSS_OF_EFFECTIVENESS=5  # sigma = 0, k = value, 0 < value < 1
uint8 MODE_LAG=6                    # actuator: first-order lag, time constant value > 0 (s)
uint8 MODE_RATE_LIMIT=7             # actuator: |du/dt| <= value (> 0, units per second)
uint8 MODE_BIAS=8                   # sensor: measured = true + value
uint8 MODE_DRIFT=9                  # sensor: measured = true + value * (t - start) (value per s)
uint8 MODE_SCALE=10                 # sensor: measured = value * true (value > 0)
uint8 MODE_NOISE=11                 # sensor: measured = true + N(0, value^2) (seeded)
uint8 MODE_GARBAGE=12               # sensor: measured uniform in [value, value2) (seeded)
uint8 MODE_DELAYED=13               # sensor: measured = its input value steps ago (value >= 1)
uint8 MODE_SLOW=14                  # sensor: a new sample every value steps (>= 1), held between
uint8 MODE_DROPOUT=15               # sensor: no valid sample (sent invalid; the consumer holds)
uint8 MODE_INTERMITTENT=16          # inner_mode on and off: period, duty (or seeded random)
# (MODE_STUCK on a sensor: the measured value holds the value it had.)

# What failed (field `target`).
uint8 TARGET_ACTUATOR=0
uint8 TARGET_SENSOR=1
uint8 TARGET_NODE=2       # a node of the graph died or was restarted (the launcher's record)

# Where the event came from (field `source`).
uint8 SOURCE_SCHEDULE=0   # the scenario file's failure schedule
uint8 SOURCE_SERVICE=1    # the injector's ~/inject or ~/clear service
uint8 SOURCE_WATCHDOG=2   # the realtime watchdog (stale command)
uint8 SOURCE_EXPIRED=3    # the end of a failure with a finite duration
uint8 SOURCE_LAUNCHER=4   # the launcher (ftc-ros run): a node event, target = TARGET_NODE

# What happened to the node (field `node_event`, target = TARGET_NODE).
uint8 NODE_DIED=1         # its process ended during the run; value = exit code (-N: signal N)
uint8 NODE_RESTARTED=2    # respawned and running again; value = restarts so far,
                          # value2 = seconds from its death to its first output after it
uint8 NODE_GAVE_UP=3      # not restarted again: the respawn limit was reached

std_msgs/Header header    # stamp = simulated time at which the event took effect
uint32 event_id
string actuator           # actuator name
uint32 index              # actuator index (0-based, order of ActuatorCommand.names)
uint8 mode
float64 value             # mode parameter (stuck value, LoE factor, hard-over side)
float64 applied_value     # u_bar actually used (resolved lock-in-place / hard-over / float value)
float64 start_time        # simulated time the failure takes effect
float64 duration          # 0 = permanent
uint8 source
string message            # human-readable summary
# Appended for sensor faults and the newer modes; zero values mean what they meant before.
uint8 target              # TARGET_*: 0 = an actuator (as before), 1 = a sensor
string sensor             # the sensor's (measured signal's) name when target = TARGET_SENSOR
uint8 inner_mode          # MODE_INTERMITTENT: the mode switched on and off (value applies to it)
float64 value2            # second mode parameter: GARBAGE upper bound
float64 period            # MODE_INTERMITTENT: period in s
float64 duty              # MODE_INTERMITTENT: on share of a period, in (0, 1]
bool random               # MODE_INTERMITTENT: each period on with probability duty (seeded)
uint64 seed               # NOISE, GARBAGE, random INTERMITTENT: draws are a function of
                          # (seed, the signal's name, step); 0 = the scenario's faults.seed
uint64 step               # control step at which it took effect
# Appended for node events (issue 14).
string node               # the node's name when target = TARGET_NODE
uint8 node_event          # NODE_* when target = TARGET_NODE
