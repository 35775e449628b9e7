# Example ftc_ros system (scenario.system: example_mrac, an outside package):
# a linear MIMO plant x' = A x + B u, y = C x with n = 2 states, M = 2 outputs
# and N = 4 actuators in two groups of two redundant actuators (parallel
# columns of B); direct MRAC (Lavretsky & Wise 2013, ch. 9). u12 loses 70 % of
# its effectiveness at 10 s, u21 60 % at 20 s. Equations: README.md.
#
#   ftc-ros check examples/ftc_example_system/scenario.yaml
#   ftc-ros run examples/ftc_example_system/scenario.yaml --out out/example
/**:
  ros__parameters:
    scenario:
      name: example_mrac
      system: example_mrac
      description: "linear MIMO plant, two groups of two actuators, direct MRAC, two LOE failures"
      dt: 0.001
      duration: 30.0
    plant:
      n: 2
      num_inputs: 4
      num_outputs: 2
      # A: open-loop unstable (eigenvalues 0.5 +- 1.32j)
      a: [0.0, 1.0,
          -2.0, 1.0]
      # B = [b11 b12 b21 b22]: b12 = 2 b11, b22 = 1.5 b21 (each group's columns parallel)
      b: [1.0, 2.0, 0.0, 0.0,
          0.5, 1.0, 1.0, 1.5]
      c: [1.0, 0.0,
          0.5, 1.0]
      x0: [0.0, 0.0]
      divergence_bound: 1000.0
    actuators:
      names: [u11, u12, u21, u22]
      groups: [0, 0, 1, 1]
    failures:
      actuators: [u12, u21]
      modes: [loe, loe]
      values: [0.3, 0.4]
      times: [10.0, 20.0]
      durations: [0.0, 0.0]
    reference:
      # a smoothed square wave of period 4 s and a slower sinusoid
      r: ["sat(2*sin(0.5*pi*t))", "0.5*sin(0.3*pi*t)"]
      a_m: [2.0, 3.0]
      y_m0: [0.0, 0.0]
    controller:
      kind: adaptive
      gamma_x: 200.0
      gamma_r: 200.0
      gamma_b: 5.0
      q: [1.0, 1.0]
      sign: [1, 1]
      k0: nominal
    report:
      recovery_threshold: 0.02
      baselines: [fixed]
