# Task spec of the mill feature ablation: config/mill.yaml without the absolute
# desired wrist yaw among the transition features.  The paper uses "all of the recorded data,
# except for the angle of the pepper mill"; the wrist yaw's absolute value says nothing about
# the grasp, and the transitions learned on it do not carry over to held-out episodes that
# twist further.  States, actions, topics and labels are those of mill.yaml (same trajectories).
#
# mill.yaml: task spec for the pepper-mill task (paper Section IV-B).  See push.yaml for the format.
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

# The paper's features (all recorded data except the mill angle) without the desired wrist yaw.
features:
  - {state: desired_synergy}
  - {state: synergy}
  - {state: synergy_torque}
  - bias

labels: {topic: true_phase, type: std_msgs/msg/Int32}

model:
  n_phases: 3
  dynamics: full          # the paper learns only B for pushing ("A trivial"); here A, B and c are learned
  phase_names: [open, contact, firm_grasp]
