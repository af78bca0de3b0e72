# Parameters of the simulator node (ros2 run star_ros sim --ros-args --params-file config/sim.yaml).
# Physical parameters (documented in star_ros/sim/README.md): physics 240 Hz, model step 0.1 s,
# arm impedance push K=300 N/m D=45 N s/m, mill K=800 N/m, orientation 30 N m/rad, fingers
# K~1 N m/rad D=0.02 N m s/rad; push box 3-4 kg, box-table friction 0.45-0.6; mill cap friction
# 0.12-0.2 N m, cap surface friction 0.8-1.0.
#
# Generated from the parameter table of star_ros.nodes.sim:
#   python -m star_ros.nodes.sim --write-config config/sim.yaml
# `/**` applies to the node under any name or namespace.
/**:
  ros__parameters:
    # Task simulated: box pushing or pepper mill. (string; one of push | mill; read-only)
    task: push
    # Who chooses the actions: the built-in exploration policy (publishes `command`) or an external controller (the simulator subscribes to `command` and applies, per step, the first command received after it published the state, unless stamped earlier than that state; none within command_timeout means a zero action). (string; one of exploration | external; read-only)
    controller: exploration
    # Sim time per wall time; 0 runs as fast as possible. (double; read-only)
    real_time_factor: 1.0
    # Seed of the domain randomization; episode i uses rng([seed, i]). (int; read-only)
    seed: 0
    # Episodes to run before the node exits; 0 runs forever. (int; read-only)
    episodes: 0
    # Transitions per episode with the external controller, and the cap of the exploration policy (whose mill episodes end when released); 0 = task default (push 30, mill 80). (int; read-only)
    max_steps: 0
    # Sim-time jump between episodes. (double; s; read-only)
    episode_gap: 1.0
    # External controller: wall time to wait for a command per step. (double; s; read-only)
    command_timeout: 2.0
    # Publish the ground-truth phase on `true_phase`. (bool; read-only)
    publish_true_phase: true
    # Publish the sim time on /clock (absolute: one clock per ROS graph). Of several simulators in one graph (two arms under /left and /right) exactly one should: two clocks would make sim time jump back and forth. Message stamps always come from this simulator's own sim time. (bool; read-only)
    publish_clock: true
    # History depth of the publishers and the command subscription. (int; read-only)
    qos_depth: 50
    # Before the first step, wait until each topic of wait_topics has at least this many matched subscriptions (0: start at once; messages published before a subscriber matched are lost to it). (int; read-only)
    wait_for_subscribers: 0
    # Topics whose subscriptions wait_for_subscribers counts (`command` only when the exploration policy publishes it; `clock`, when publish_clock is set: the /clock readers, i.e. the nodes with use_sim_time). (string_array; read-only)
    wait_topics: [marker_pose, command]
    # Longest wait for the subscribers; then the simulation starts anyway, with a warning. (double; s; read-only)
    wait_timeout: 30.0
    # rclpy executor. (string; one of single_threaded | events; read-only)
    executor: single_threaded
