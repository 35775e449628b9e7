# Kamali et al. 2017, Section 6, with measurement noise and a sensor bias: what the
# robust modifications of the adaptive law are for (docs/kamali2017.md, "Measurement
# noise and the robust modifications"). The paper's plant, failures, gains and dt; both
# outputs measured with Gaussian noise from t = 0, y1 biased by +0.02 from t = 150 s;
# 2000 s (4 M steps per run), recorded every 20th step (the bag stays ~50 MB):
#
#   ftc-ros run config/kamali2017_noise.yaml --out out/noise --record-every 20
#
# The main run is the paper's law (controller.modification none); report.variants runs
# the same scenario with each modification beside it, for variants.png. Every value
# below that is not the paper's was tuned on 200-1000 s runs (docs, the same section).
# CI runs at most 200 s of it (tests/test_noise_study.py).
/**:
  ros__parameters:
    scenario:
      name: kamali2017_noise
      system: kamali
      description: "Kamali et al. 2017, Section 6, with measurement noise and a sensor bias"
      dt: 0.0005                   # 2 kHz: Gamma_1 = 250 is stiff at 1 kHz (docs/kamali2017.md)
      duration: 2000.0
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
    sensor_faults:
      # noise: sd 0.01 on each output, white at the 2 kHz step. Enough to make the paper's
      # law drift (||theta|| ~ +0.03/s, then a loss of stability near the end of 2000 s),
      # small beside the reference (1): the noise-free floor is 1.4e-5.
      # bias: +0.02 (2 noise sd) on y1 from 150 s, after both failures have been
      # absorbed; the law tracks the measured y1, so the true y1 settles 0.02 low.
      signals: [y1, y2, y1]
      modes: [noise, noise, bias]
      values: [0.01, 0.01, 0.02]     # noise standard deviations, then the bias
      times: [0.0, 0.0, 150.0]
    faults:
      seed: 1                        # the noise's counter-based RNG: the run is reproducible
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
      # one per modification, each at the value that does best on this scenario
      # (scanned at 500-1000 s; docs/kamali2017.md):
      # * sigma 0.05: the leak is sigma*Gamma_1 = 2.5/s on theta_1 but only sigma on the
      #   integral; below ~0.03 the integral settles high (|e|/sigma) and its noise-driven
      #   robust term spoils tracking (0.02: RMS ||e|| 0.18); above, the bias toward 0 does
      #   (0.1: 0.07, 0.3: 0.13). 0.05 leaves ~0.045.
      # * e_mod nu 1: the leak nu*||e|| vanishes with e, so with ||e|| ~ 0.02 it needs a
      #   large nu; 0.01-0.03 still drift (growth 1.4 at 500 s), 0.1-0.5 bounded but
      #   tracking 0.08-0.18, 1 bounded with 0.04, 3 loses tracking (0.5).
      # * projection [5.5, 0.7, 0.4]: the noise-free 200 s run's maxima (theta_1 4.47,
      #   theta_2 0.55, integral 0.29) with ~25-40 % margin, so the balls hold theta* of
      #   every failure pattern reached (a ball tighter than theta* breaks matching:
      #   [1.5, 0.6, 0.3] diverges at 62.5 s noise-free).
      # * dead_zone 0.05: just above the noise's effect on the measured ||e|| (the norm of
      #   two N(0, 0.01^2) samples exceeds 0.05 with probability exp(-12.5) = 4e-6).
      variants: ["controller.modification=sigma; controller.sigma=0.05",
                 "controller.modification=e_mod; controller.e_mod_nu=1.0",
                 "controller.modification=projection; controller.projection_bounds=[5.5, 0.7, 0.4]",
                 "controller.modification=dead_zone; controller.dead_zone=0.05"]
