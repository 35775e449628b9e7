rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 1020000000
  starting_time:
    nanoseconds_since_epoch: 0
  message_count: 5050
  topics_with_message_count:
  - topic_metadata:
      name: /ftc/scenario
      type: std_msgs/msg/String
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 1
        reliability: reliable
        durability: transient_local
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
    message_count: 1
  - topic_metadata:
      name: /ftc/provenance
      type: std_msgs/msg/String
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 1
        reliability: reliable
        durability: transient_local
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
    message_count: 1
  - topic_metadata:
      name: /plant/state
      type: ftc_msgs/msg/PlantState
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_9fa2ef3cd7b878d162a998d0fa26165821bc7b92ccd9e64a74cd4d9ddbdd5bc5
    message_count: 1001
  - topic_metadata:
      name: /reference/state
      type: ftc_msgs/msg/ReferenceState
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_45fce3811e4b02b27279c00e9dface95173c43af87a6a3947cf54678e4d6ad02
    message_count: 1042
  - topic_metadata:
      name: /actuators/command
      type: ftc_msgs/msg/ActuatorCommand
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_1c1b9f1a1effb31d80daad4636daefd8efe2591d4a1c377b0663d38ca2f36dc5
    message_count: 1000
  - topic_metadata:
      name: /actuators/applied
      type: ftc_msgs/msg/ActuatorCommand
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_1c1b9f1a1effb31d80daad4636daefd8efe2591d4a1c377b0663d38ca2f36dc5
    message_count: 1000
  - topic_metadata:
      name: /failures/events
      type: ftc_msgs/msg/FailureEvent
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: transient_local
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      - history: unknown
        depth: 0
        reliability: reliable
        durability: transient_local
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_ec0a24179982d27058744a0b4527d37da0950b96c5393094e39b66b524c3cd7b
    message_count: 2
  - topic_metadata:
      name: /controller/status
      type: ftc_msgs/msg/ControllerStatus
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_e9afb7cde0a9c6f8e74b837929cec569c3354327e0a7a12b438d05c970d31ff7
    message_count: 1000
  - topic_metadata:
      name: /failures/state
      type: ftc_msgs/msg/FailureState
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: transient_local
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_c1e35ceae18c1fd2542f94d7deff4e26b7eae85f1c636ada26a394d5731bea5b
    message_count: 2
  - topic_metadata:
      name: /diagnostics
      type: diagnostic_msgs/msg/DiagnosticArray
      serialization_format: cdr
      offered_qos_profiles:
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      - history: unknown
        depth: 0
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e
    message_count: 1
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - bag_0.mcap
  files:
  - path: bag_0.mcap
    starting_time:
      nanoseconds_since_epoch: 0
    duration:
      nanoseconds: 1020000000
    message_count: 5050
  custom_data:
    ftc_ros.scenario: |
      /**:
        ros__parameters:
          scenario:
            name: kamali2017
            system: kamali
            description: 'Kamali et al. 2017, Section 6 (eq. (55)-(56))'
            dt: 0.001
            duration: 1.0
          plant:
            n: 3
            num_inputs: 4
            num_outputs: 2
            num_disturbances: 1
            a: [-1.0, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, -2.0]
            a_d: [-0.1, 0.4, 0.4, 0.1, -0.7, 0.3, 0.2, 0.3, 0.1]
            b: [0.5, 1.0, 0.25, 0.75, 1.0, 2.0, 1.5, 4.5, 1.5, 3.0, 1.0, 3.0]
            b_f: [1.0, 2.0, 0.0]
            c: [1.0, 1.0, 0.5, 1.0, 0.5, 0.25]
            x0: [0.1, 0.0, 0.5]
            delay: '4 + 0.5*sin(t)'
            delay_max: 4.5
            disturbance: ['0.4*sin(0.1*t) + 0.3']
            divergence_bound: 1000.0
          actuators:
            names: [u11, u12, u21, u22]
            groups: [0, 0, 1, 1]
          failures:
            actuators: [u12]
            modes: [stuck]
            values: [-1.0]
            times: [0.3]
            durations: [0.0]
          reference:
            r: ['1', '1']
            a_m: [1.0, 1.0]
            y_m0: [0.0, 0.0]
          controller:
            kind: adaptive
            lambda: [1.0, 2.0, 1.0]
            gamma: [250.0, 20.0]
            gamma_i: [0.01, 0.01]
            sign_d: [1, -1]
            robust: abs
            robust_boundary: 0.01
            theta0: zero
            substeps: 1
            freeze_time: 50.0
          report:
            recovery_threshold: 0.01
            baselines: [frozen, fixed]
    ftc_ros.provenance: '{"ftc_ros": "0.1.0", "git_commit": "cebc9ed6ba93630acc05ed39102b8d15d4192e3e", "git_dirty": "false", "mcap": "1.6.0", "mcap_ros2": "0.6.0", "numba": "0.68.1", "numpy": "2.4.6", "python": "3.11.7", "rclpy": "9.1.2", "rosbags": "0.11.9", "scipy": "1.17.1"}'
    ftc_ros.recording: '{"drain": {"cut": false, "ended": "quiet", "messages": 0, "seconds": 0.302}, "finalized": true, "flush_period_s": 0.5, "log_time": "header stamp (simulated time)", "messages": {"/actuators/applied": 1000, "/actuators/command": 1000, "/controller/status": 1000, "/diagnostics": 1, "/failures/events": 2, "/failures/state": 2, "/plant/state": 1001, "/reference/state": 1042}, "missing_steps": 0, "mode": "lockstep", "not_published": [], "stamp_time": true, "steps": {"/actuators/applied": {"first_step": 0, "gaps": 0, "last_step": 999, "messages": 1000, "missing_steps": 0, "repeats": 0}, "/actuators/command": {"first_step": 0, "gaps": 0, "last_step": 999, "messages": 1000, "missing_steps": 0, "repeats": 0}, "/controller/status": {"first_step": 0, "gaps": 0, "last_step": 999, "messages": 1000, "missing_steps": 0, "repeats": 0}, "/plant/state": {"first_step": 0, "gaps": 0, "last_step": 1000, "messages": 1001, "missing_steps": 0, "repeats": 0}, "/reference/state": {"first_step": 0, "gaps": 0, "last_step": 1020, "messages": 1042, "missing_steps": 0, "repeats": 21}}}'
  ros_distro: kilted
