# Task spec of the feature ablation: config/push.yaml with the paper's transition
# features only (the hand relative to its desired position, and the bias; Section IV-A).
# States, actions, topics and labels are those of push.yaml, so both specs assemble the very
# same trajectories from a bag; only phi(s) differs.
#
# push.yaml: how messages become STAR model steps (s_t, a_t) for the pushing task
# (paper Section IV-A).  Read by the trainer (from bags) and the estimator (live topics)
# through the same assembler, so offline and online states are identical.
#
# Units: metres, radians, newtons; stamps from header.stamp (sim time under use_sim_time).
task: push
version: 1

# What starts a model step.  `trigger: <topic>` makes one step per message on that topic
# (here the commanded action); `period: <seconds>` would make one step per period instead.
# Every other topic must have a message whose header stamp lies within `tolerance` seconds
# of the step's stamp, else the step is skipped and counted.  A gap of more than
# `episode_gap` seconds between steps starts a new episode (the filter is reset).
step:
  trigger: command
  tolerance: 0.02     # s
  episode_gap: 0.5    # s

# Topics read (relative names, so remapping and namespaces work) and their types.
topics:
  hand_pose:         {type: geometry_msgs/msg/PoseStamped}   # measured right-hand (end-effector) pose
  desired_hand_pose: {type: geometry_msgs/msg/PoseStamped}   # impedance-controller set-point
  marker_pose:       {type: geometry_msgs/msg/PoseStamped}   # box marker
  command:           {type: sensor_msgs/msg/JointState}      # action: name = action names, position = values

# State s_t.  `field` is a path into the message: PoseStamped -> position.x|y|z or yaw;
# JointState -> position|velocity|effort plus `joint: NAME` (one joint) or
# `projection: NAME` (weighted sum over joints, weights in `projections:`).
state:
  - {name: hand_x,    topic: hand_pose,         field: position.x}
  - {name: hand_y,    topic: hand_pose,         field: position.y}
  - {name: desired_x, topic: desired_hand_pose, field: position.x}
  - {name: desired_y, topic: desired_hand_pose, field: position.y}
  - {name: box_x,     topic: marker_pose,       field: position.x}
  - {name: box_y,     topic: marker_pose,       field: position.y}

# Action a_t: the change of the desired hand position applied during step t.
action:
  - {name: push_dx, topic: command, field: position, joint: push_dx}
  - {name: push_dy, topic: command, field: position, joint: push_dy}

# Transition features phi(s): the hand relative to its desired position and the bias, as in
# the paper (push.yaml adds the box relative to the hand).
features:
  - {diff: [hand_x, desired_x]}
  - {diff: [hand_y, desired_y]}
  - bias

# Optional ground truth (simulator only): the i-th message on this topic within an
# episode is the true phase index of the episode's i-th transition (s_i -> s_{i+1}).
labels: {topic: true_phase, type: std_msgs/msg/Int32}

# Model defaults for the trainer (command-line options override them).
model:
  n_phases: 3
  dynamics: b_only        # paper: A known (identity), only B learned
  phase_names: [free, stiction, sliding]
