# Cooperating manipulators: which joint fails (6) x the torque it sticks at
# (-30 to 30 N m, 5 values) x when (1 to 8 s of the 10 s move, 4 values) =
# 120 cases of the shipped 10 s scenario.
#
#   ftc-ros campaign run config/campaigns/arms_joint_sweep.yaml --out out/arms_sweep
#   ftc-ros campaign report out/arms_sweep
#
# The format: docs/campaigns.md.
campaign:
  name: arms_joint_sweep
  base: ../cooperating_arms.yaml
  description: "one joint of either arm stuck at a torque in [-30, 30] N m at 1 to 8 s"
set:
  failures.modes: [stuck]
axes:
  - key: failures.actuators[0]
    values: [arm1_joint1, arm1_joint2, arm1_joint3, arm2_joint1, arm2_joint2, arm2_joint3]
  - key: failures.values[0]
    range: [-30.0, 30.0]
    num: 5
  - key: failures.times[0]
    range: [1.0, 8.0]
    num: 4
