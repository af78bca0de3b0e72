# A Franka Panda (panda-gym PandaPush-v3, PyBullet) pushing a cube, position-controlled by IK.
task: panda_push
version: 1
step: {trigger: cmd_vel, tolerance: 0.005, episode_gap: 0.5}
topics:
  cmd_vel:     {type: geometry_msgs/msg/TwistStamped}
  ee_pose:     {type: geometry_msgs/msg/PoseStamped}
  ee_twist:    {type: geometry_msgs/msg/TwistStamped}
  object_pose: {type: geometry_msgs/msg/PoseStamped}
state:
  - {name: ee_x, topic: ee_pose, field: pose.position.x}
  - {name: ee_y, topic: ee_pose, field: pose.position.y}
  - {name: ee_z, topic: ee_pose, field: pose.position.z}
  - {name: ee_vx, topic: ee_twist, field: twist.linear.x}
  - {name: ee_vy, topic: ee_twist, field: twist.linear.y}
  - {name: ee_vz, topic: ee_twist, field: twist.linear.z}
  - {name: cube_x, topic: object_pose, field: pose.position.x}
  - {name: cube_y, topic: object_pose, field: pose.position.y}
action:
  - {name: vx, topic: cmd_vel, field: twist.linear.x}
  - {name: vy, topic: cmd_vel, field: twist.linear.y}
  - {name: vz, topic: cmd_vel, field: twist.linear.z}
features:
  - {norm: [[cube_x, cube_y], [ee_x, ee_y]]}
  - {diff: [cube_x, ee_x]}
  - {diff: [cube_y, ee_y]}
  - ee_vx
  - ee_vy
  - bias
model:
  dynamics: b_only
  dynamics_groups:
    - {name: arm, states: [ee_x, ee_y, ee_z, ee_vx, ee_vy, ee_vz], across_phases: shared, dynamics: full}
    - {name: cube, states: [cube_x, cube_y], across_phases: switching, dynamics: b_only}
