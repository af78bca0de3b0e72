# Parameters of `ros2 run star_ros estimator` (docs/ros.md).
#
# Generated from the parameter table of star_ros.nodes.estimator:
#   python -m star_ros.nodes.estimator --write-config config/estimator.yaml
# `/**` applies to the node under any name or namespace.
/**:
  ros__parameters:
    # Model file written by the trainer (.npz). Required. Setting it at runtime reloads the model (the old one stays if the new one cannot be loaded). (string; changeable at runtime)
    model_file: ''
    # Task spec YAML (a path, or a shipped spec by name: push, mill); empty: the spec stored in the model file metadata (task_spec) by the trainer. Setting it at runtime reloads. (string; changeable at runtime)
    task_spec: ''
    # Names of the K phases (PhaseEstimate.phase_names, phase/change); empty: from the model metadata or the task spec model.phase_names, else phase_0..phase_K-1. A list of another length than K is refused, at start-up and when set. (string_array; changeable at runtime)
    phase_names: []
    # diagnostic_msgs hardware_id of the status: the robot or arm whose inputs this estimator reads (e.g. left_arm); empty: none. (string; read-only)
    hardware_id: ''
    # Queue depth of the input subscriptions. (int; messages; read-only)
    input_qos_depth: 100
    # Reliability of the input subscriptions (sensor-data QoS is best effort; reliable needs reliable publishers). (string; one of best_effort | reliable; read-only)
    input_reliability: best_effort
    # Queue depth of the (reliable) outputs: steps a slow subscriber may lag behind before it loses any. (int; messages; read-only)
    output_qos_depth: 100
    # Fill StatePrediction.covariance (n x n, row-major); false leaves it empty. (bool; read-only)
    publish_covariance: true
    # Period of the /diagnostics status (> 0). (double; s; read-only)
    diagnostics_period: 1.0
    # Steps that may wait for late messages of other topics before they are resolved with what has arrived. (int; steps; read-only)
    max_pending_steps: 8
    # Before subscribing to the inputs, wait until phase has at least this many matched subscriptions (at most wait_timeout s), so that a recorder or controller started with the estimator gets its first estimate; 0: subscribe at once. (int; subscriptions; read-only)
    wait_for_subscribers: 0
    # Longest wait for wait_for_subscribers; then the inputs are subscribed anyway, with a warning. (double; s; read-only)
    wait_timeout: 30.0
    # rclpy executor: events (EventsExecutor driven by spin_once, cheapest) or single_threaded. (string; one of events | single_threaded; read-only)
    executor: events
