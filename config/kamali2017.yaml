# Kamali, Sheikholeslam, Askari 2017, Section 6: MIMO plant with unknown
# time-varying state delay, disturbance and two groups of two actuators;
# u12 sticks at -1 from t = 60 s, u21 at 0.5 from t = 100 s.
# Signs lost by the PDF extraction and the choices made: docs/kamali2017.md.
#
#   ftc-ros run config/kamali2017.yaml --mode offline --out out/kamali
#   ros2 run ftc_ros plant_sim --ros-args --params-file config/kamali2017.yaml
/**:
  ros__parameters:
    scenario:
      name: kamali2017
      system: kamali
      description: "Kamali et al. 2017, Section 6 (eq. (55)-(56))"
      dt: 0.0005                   # 2 kHz: Gamma_1 = 250 is stiff at 1 kHz (docs/kamali2017.md)
      duration: 200.0
    plant:
      n: 3
      num_inputs: 4
      num_outputs: 2
      num_disturbances: 1
      # A = diag(-1, 0.5, -2)            (eq. (55))
      a: [-1.0, 0.0, 0.0,
          0.0, 0.5, 0.0,
          0.0, 0.0, -2.0]
      # A_d: minus signs placed in rows 1 and 2 (docs/kamali2017.md)
      a_d: [-0.1, 0.4, 0.4,
            0.1, -0.7, 0.3,
            0.2, 0.3, 0.1]
      # B = [b11 b12 b21 b22]
      b: [0.5, 1.0, 0.25, 0.75,
          1.0, 2.0, 1.5, 4.5,
          1.5, 3.0, 1.0, 3.0]
      b_f: [1.0, 2.0, 0.0]
      c: [1.0, 1.0, 0.5,
          1.0, 0.5, 0.25]
      x0: [0.1, 0.0, 0.5]
      delay: "4 + 0.5*sin(t)"
      delay_max: 4.5
      disturbance: ["0.4*sin(0.1*t) + 0.3"]
      divergence_bound: 1000.0    # |x| beyond this ends the run as diverged
    actuators:
      names: [u11, u12, u21, u22]
      groups: [0, 0, 1, 1]
    failures:
      actuators: [u12, u21]
      modes: [stuck, stuck]
      values: [-1.0, 0.5]
      times: [60.0, 100.0]
      durations: [0.0, 0.0]
    reference:
      r: ["1", "1"]
      a_m: [1.0, 1.0]
      y_m0: [0.0, 0.0]
    controller:
      kind: adaptive
      lambda: [1.0, 2.0, 1.0]      # Lambda(s) = (s + 1)^2, so nu0 = 3
      gamma: [250.0, 20.0]         # Gamma_1, Gamma_2
      gamma_i: [0.01, 0.01]        # gamma_I1, gamma_I2
      sign_d: [1, -1]              # sign(d_a1), sign(d_a2) from K_pa = C B_a (A6)
      robust: abs                  # integral of |e_i| (eq. (37))
      robust_boundary: 0.01        # sat(e/0.01) for sign(e): no chattering floor
      theta0: zero
      freeze_time: 50.0
    report:
      recovery_threshold: 0.01
      baselines: [frozen, fixed]
