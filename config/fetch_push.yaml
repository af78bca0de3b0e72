# Task spec: pushing a block with the Fetch arm of gymnasium-robotics (MuJoCo), a robot this
# project did not write (star_ros/robots/fetch/).  Format: config/push.yaml, README "Task specs".
#
# The arm is position-controlled: a Cartesian velocity command (TwistStamped, 25 Hz) moves
# the gripper's set-point, and the gripper tracks part of it.  The block pose comes from a
# mocap-like marker at 125 Hz on its own clock; the wrench is the contact force between the
# block and the gripper (world frame).  Units: metres, seconds, newtons.
task: fetch_push
version: 1

step:
  trigger: cmd_vel
  tolerance: 0.005    # s: the marker's 125 Hz samples are at most 4 ms from a step
  episode_gap: 0.5    # s

topics:
  cmd_vel:          {type: geometry_msgs/msg/TwistStamped}    # velocity command (the action)
  gripper_pose:     {type: geometry_msgs/msg/PoseStamped}     # grip site, forward kinematics
  gripper_twist:    {type: geometry_msgs/msg/TwistStamped}    # grip site velocity
  finger_wrench:    {type: geometry_msgs/msg/WrenchStamped}   # contact force on the fingers
  mocap/block_pose: {type: geometry_msgs/msg/PoseStamped}     # block marker

state:
  - {name: gripper_x, topic: gripper_pose,     field: position.x}
  - {name: gripper_y, topic: gripper_pose,     field: position.y}
  - {name: gripper_z, topic: gripper_pose,     field: position.z}
  - {name: gripper_vx, topic: gripper_twist,   field: linear.x}
  - {name: gripper_vy, topic: gripper_twist,   field: linear.y}
  - {name: gripper_vz, topic: gripper_twist,   field: linear.z}
  - {name: block_x,   topic: mocap/block_pose, field: position.x}
  - {name: block_y,   topic: mocap/block_pose, field: position.y}
  - {name: force_x,   topic: finger_wrench,    field: force.x}
  - {name: force_y,   topic: finger_wrench,    field: force.y}

action:
  - {name: vx, topic: cmd_vel, field: linear.x}
  - {name: vy, topic: cmd_vel, field: linear.y}
  - {name: vz, topic: cmd_vel, field: linear.z}

# Transition features phi(s).  Contact begins when the gripper reaches the block, which
# is a distance, whatever the direction of the push: `norm` gives it (metres).  The block
# relative to the gripper (signed, per axis) and the gripper's velocity (where it is heading)
# stay beside it.  The contact force is in the state as a transition-only observation but
# not in phi: with it, held-out segmentation is the same and the 10-step block forecast is
# worse, since a forecast cannot know a future contact force (it holds the last one) --
# `python -m star_ros.demo.fetch_study` prints this ablation (star_K2_force) on every seed.
features:
  - {norm: [[block_x, block_y], [gripper_x, gripper_y]]}
  - {diff: [block_x, gripper_x]}
  - {diff: [block_y, gripper_y]}
  - gripper_vx
  - gripper_vy
  - bias

labels: {topic: true_phase, type: std_msgs/msg/Int32}

# Model defaults.  The arm is position-controlled: its own dimensions (where the gripper goes
# under a velocity command, and how fast) follow one tracking model whatever the block does,
# so they are `shared` by all phases; the block's dimensions switch with the phase; the contact
# force is a transition-only observation (`observed`: in the features, not predicted).
model:
  n_phases: 2
  dynamics: b_only
  phase_names: [free, push]
  dynamics_groups:
    - {name: arm,   states: [gripper_x, gripper_y, gripper_z, gripper_vx, gripper_vy, gripper_vz],
       across_phases: shared, dynamics: full}
    - {name: block, states: [block_x, block_y], across_phases: switching, dynamics: b_only}
    - {name: force, states: [force_x, force_y], across_phases: observed}
