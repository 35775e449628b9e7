# Every single-actuator stuck failure of the Kamali 2017 plant: which actuator
# (4) x stuck value in [-2, 2] (7) x failure time in [20, 150] s (8) = 224 cases
# of the paper's 200 s scenario at the paper's step (dt = 5e-4 s).
#
#   ftc-ros campaign run config/campaigns/kamali_stuck_sweep.yaml --out out/sweep
#   ftc-ros campaign report out/sweep
#
# The format: docs/campaigns.md.
campaign:
  name: kamali_stuck_sweep
  base: ../kamali2017.yaml
  description: "one actuator stuck at a value in [-2, 2] at a time in [20, 150] s"
set:
  # one failure instead of the paper's two (its actuator, value and time are swept)
  failures.actuators: [u11]
  failures.modes: [stuck]
  failures.values: [0.0]
  failures.times: [60.0]
  failures.durations: [0.0]
axes:
  - key: failures.actuators[0]
    values: [u11, u12, u21, u22]
  - key: failures.values[0]
    range: [-2.0, 2.0]
    num: 7
  - key: failures.times[0]
    range: [20.0, 150.0]
    num: 8
