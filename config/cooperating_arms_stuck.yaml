# Cooperating manipulators, the paper's geometry and move, with a NONZERO
# stuck torque: at t = 3 s joint 2 of arm 1 sticks at 10 N m. This lies
# outside the paper's proof: the matching value rho* = E^T sigma tau_bar
# then depends on the object pose (through E), so rho is not a constant to
# adapt to (docs/cooperating_arms.md). Everything else is as in
# config/cooperating_arms.yaml.
#
#   ftc-ros run config/cooperating_arms_stuck.yaml --mode offline --out out/arms_stuck
/**:
  ros__parameters:
    scenario:
      name: cooperating_arms_stuck
      system: cooperating_arms
      description: "Two 3-joint arms move an object (1, 1) -> (2, 2); arm 1 joint 2 sticks at 10 N m at t = 3 s"
      dt: 0.001
      duration: 10.0
    arms:
      count: 2
      joints: 3
      # arm 1 on the left, arm 2 on the right, both on the floor (y = 0)
      bases: [-0.5, 0.0,
              3.5, 0.0]
      base_angles: [0.0, 0.0]
      elbows: [-1, 1]               # both elbows up
      # link 1: 4 kg / 2 m, link 2: 2 kg / 1 m (paper); wrist: 0.5 kg / 0.25 m (chosen)
      link_lengths: [2.0, 1.0, 0.25,
                     2.0, 1.0, 0.25]
      link_masses: [4.0, 2.0, 0.5,
                    4.0, 2.0, 0.5]
      link_com: [1.0, 0.5, 0.125,
                 1.0, 0.5, 0.125]   # uniform rods: centre of mass at mid-link
      link_inertias: [1.3333333333333333, 0.16666666666666666, 0.0026041666666666665,
                      1.3333333333333333, 0.16666666666666666, 0.0026041666666666665]
      # arm 1 holds the left end of the object, arm 2 the right end
      grasp_offsets: [-0.25, 0.0,
                      0.25, 0.0]
      grasp_angles: [0.0, 3.141592653589793]
    object:
      mass: 1.0
      inertia: 4.0
      length: 0.5
      pose0: [1.0, 1.0, 0.0]
      velocity0: [0.0, 0.0, 0.0]
    plant:
      gravity: [0.0, -9.81]         # vertical plane
      divergence_bound: 100.0
      singularity_threshold: 0.001
    actuators:
      names: [arm1_joint1, arm1_joint2, arm1_joint3, arm2_joint1, arm2_joint2, arm2_joint3]
      groups: [0, 0, 0, 1, 1, 1]
      lower_limits: [-1000.0, -1000.0, -1000.0, -1000.0, -1000.0, -1000.0]
      upper_limits: [1000.0, 1000.0, 1000.0, 1000.0, 1000.0, 1000.0]
    failures:
      actuators: [arm1_joint2]
      modes: [stuck]
      values: [10.0]                # N m: nonzero, outside the paper's proof
      times: [3.0]
      durations: [0.0]
    reference:
      start: [1.0, 1.0, 0.0]
      goal: [2.0, 2.0, 0.0]
      start_time: 0.0
      move_time: 10.0
    controller:
      kind: adaptive
      lambda: [5.0, 5.0, 5.0]       # Lambda of eq. (10)
      k0: [100.0, 100.0, 100.0]     # K_0: initial K estimate of the failure-free pattern
      gamma_theta: 20.0             # Gamma_theta of eq. (14)
      gamma_rho: 200.0              # Gamma_rho of eq. (15)
      gamma_k: 10.0                 # gamma of eq. (16)
      theta0_scale: 0.9             # initial estimates: 90 % of the true theta_z
      max_failures: 3
      prune_threshold: 0.02
      prune_samples: 1001
    report:
      recovery_threshold: 0.001
      baselines: [computed_torque]
