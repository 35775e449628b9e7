# A change of one actuator's failure mode, as applied by the failure injector.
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

# Where the event came from (field `source`).
uint8 SOURCE_SCHEDULE=0   # the scenario file's failure schedule
uint8 SOURCE_SERVICE=1    # the injector's ~/inject or ~/clear service
uint8 SOURCE_WATCHDOG=2   # the realtime watchdog (stale command)
uint8 SOURCE_EXPIRED=3    # the end of a failure with a finite duration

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
