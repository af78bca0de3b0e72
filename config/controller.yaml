# Parameters of `ros2 run star_ros controller` (README.md).
#
# Generated from the parameter table of star_ros.nodes.controller:
#   python -m star_ros.nodes.controller --write-config config/controller.yaml
# `/**` applies to the node under any name or namespace.
/**:
  ros__parameters:
    # Model file written by the trainer (.npz). Required. (string; read-only)
    model_file: ''
    # Task spec YAML (a path, or push / mill); empty: the spec in the model metadata. (string; read-only)
    task_spec: ''
    # YAML file with a top-level control: section; empty: the task spec's control: section, else the one star_ros.control ships for the task. (string; read-only)
    control_spec: ''
    # Initial goal (the control spec's goal dimensions, e.g. [box_x] in m, or the mill angle offset in rad); empty: none until a message on the goal topic. (double_array; read-only)
    goal: []
    # Planning horizon; 0: the control spec's. (int; model steps; read-only)
    horizon: 0
    # Action sequences per CEM iteration; 0: the control spec's. (int; read-only)
    samples: 0
    # CEM iterations per step; 0: the control spec's. (int; read-only)
    iterations: 0
    # Phase rollout per sample: the phase mixture, or sampled phase paths. (string; one of mixture | sampled; read-only)
    rollout: mixture
    # Sampled phase paths per action sequence (rollout sampled). (int; read-only)
    particles: 4
    # Seed of the planner's sampling. (int; read-only)
    seed: 0
    # Queue depth of the input subscriptions. (int; messages; read-only)
    input_qos_depth: 100
    # Reliability of the state subscriptions. (string; one of best_effort | reliable; read-only)
    input_reliability: best_effort
    # Queue depth of the (reliable) outputs. (int; messages; read-only)
    output_qos_depth: 50
    # Steps that may wait for late messages before being resolved. (int; steps; read-only)
    max_pending_steps: 8
    # Period of the diagnostics message. (double; s; read-only)
    diagnostics_period: 1.0
    # rclpy executor. (string; one of events | single_threaded; read-only)
    executor: events
