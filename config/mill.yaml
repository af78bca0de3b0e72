# Task spec for the pepper-mill task (paper Section IV-B).  See push.yaml for the format.
task: mill
version: 1

step:
  trigger: command
  tolerance: 0.02
  episode_gap: 0.5

topics:
  joint_states:      {type: sensor_msgs/msg/JointState}      # all arm and finger joints
  desired_joint_states: {type: sensor_msgs/msg/JointState}   # finger impedance set-points
  finger_torques:    {type: sensor_msgs/msg/JointState}      # measured finger joint torques (effort)
  desired_hand_pose: {type: geometry_msgs/msg/PoseStamped}   # right-hand set-point (wrist yaw about the mill axis)
  marker_pose:       {type: geometry_msgs/msg/PoseStamped}   # marker on the mill's cap
  command:           {type: sensor_msgs/msg/JointState}

# Eigengrasp (finger synergy) of the right hand: unit-norm weights over finger joints.
# Filled in by the simulator's hand model (star_ros.sim.hand.eigengrasp(): the top grasp of
# the mill cap, relative flexion 1 : 0.55 : 0.45 of joints 1, 2, 3 of every finger); joint
# names follow {left,right}_{thumb,index,middle,ring,little}_joint_{1,2,3}.  The synergy is
# the weighted sum of the joint angles (0 = open, straight fingers; first contact with the
# cap near 3.3 rad), the synergy torque the same sum of the finger torques (N m).
projections:
  eigengrasp:
    right_thumb_joint_1: 0.364541
    right_thumb_joint_2: 0.200498
    right_thumb_joint_3: 0.164044
    right_index_joint_1: 0.364541
    right_index_joint_2: 0.200498
    right_index_joint_3: 0.164044
    right_middle_joint_1: 0.364541
    right_middle_joint_2: 0.200498
    right_middle_joint_3: 0.164044
    right_ring_joint_1: 0.364541
    right_ring_joint_2: 0.200498
    right_ring_joint_3: 0.164044
    right_little_joint_1: 0.364541
    right_little_joint_2: 0.200498
    right_little_joint_3: 0.164044

state:
  - {name: desired_wrist_yaw, topic: desired_hand_pose,    field: yaw, unwrap: true}
  - {name: desired_synergy,   topic: desired_joint_states, field: position, projection: eigengrasp}
  - {name: synergy,           topic: joint_states,         field: position, projection: eigengrasp}
  - {name: synergy_torque,    topic: finger_torques,       field: effort,   projection: eigengrasp}
  - {name: mill_angle,        topic: marker_pose,          field: yaw, unwrap: true}

action:
  - {name: synergy_delta,  topic: command, field: position, joint: synergy_delta}
  - {name: wrist_rotation, topic: command, field: position, joint: wrist_rotation}

# Paper: the features are all recorded data except the mill angle.
features:
  - {state: desired_wrist_yaw}
  - {state: desired_synergy}
  - {state: synergy}
  - {state: synergy_torque}
  - bias

labels: {topic: true_phase, type: std_msgs/msg/Int32}

model:
  n_phases: 3
  dynamics: full          # the paper learns only B for pushing ("A trivial"); here A, B and c are learned
  phase_names: [open, contact, firm_grasp]

# Phase-aware MPC (`controller` node, star_ros.control; ignored by the estimator and trainer).
control:
  goal:
    topic: goal
    type: std_msgs/msg/Float64
    dims: {mill_angle: data}        # turn the mill by this angle (rad) ...
    relative: true                  # ... from its angle at the episode's first step
    tolerance: {mill_angle: 0.1}    # rad
  weights: {mill_angle: 1.0}
  terminal_weight: 5.0
  action_bounds: {synergy_delta: [-0.3, 0.3], wrist_rotation: [-0.14, 0.14]}
  action_weight: 0.01
  # squeeze until the model is sure of the grasp (STAR sees it coming from the torque)
  phase_goal: {phase: firm_grasp, weight: 30.0}
  constraints:
    # turning the wrist without a firm grasp slips over the cap (wears it, no turn)
    - {name: no_turn_without_firm_grasp, unless_phases: [firm_grasp], action: wrist_rotation,
       max_abs: 0.02, weight: 100.0}
  horizon: 20
  samples: 256
  iterations: 4
