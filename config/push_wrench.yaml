# Task spec for pushing with a wrist force/torque sensor and a Cartesian impedance controller
# (a real robot's topics, no custom command message): the state from the measured hand pose,
# the wrist wrench and the box marker; the action from the controller's equilibrium pose.
# See push.yaml for the format; the simulator publishes every topic used here.
#
# On a robot, remap the names, e.g. (franka_ros / cartesian_impedance_example_controller):
#   -r desired_hand_pose:=/cartesian_impedance_example_controller/equilibrium_pose
#   -r wrench:=/franka_state_controller/F_ext   -r hand_pose:=/ee_pose
task: push_wrench
version: 1

# One step per measured hand pose (one per control step: 0.1 s in the simulator).
step:
  trigger: hand_pose
  tolerance: 0.02     # s
  episode_gap: 0.5    # s

topics:
  hand_pose:         {type: geometry_msgs/msg/PoseStamped}    # measured end-effector pose
  wrench:            {type: geometry_msgs/msg/WrenchStamped}  # wrist F/T sensor (frame right_palm)
  marker_pose:       {type: geometry_msgs/msg/PoseStamped}    # box marker
  desired_hand_pose: {type: geometry_msgs/msg/PoseStamped}    # impedance equilibrium pose (set-point)

# State s_t.  force.z of the wrist frame points along the push (the palm's normal): the
# contact force on the box; force.x carries the hand's weight.
state:
  - {name: hand_x,  topic: hand_pose,   field: position.x}
  - {name: hand_y,  topic: hand_pose,   field: position.y}
  - {name: force_z, topic: wrench,      field: force.z}
  - {name: box_x,   topic: marker_pose, field: position.x}
  - {name: box_y,   topic: marker_pose, field: position.y}

# Action a_t = set-point(t+1) - set-point(t): how far the controller moved its equilibrium
# during step t.  Step t is complete only once the set-point of step t+1 is known, so the
# estimator publishes the phase of each transition one step later than with a command topic.
action:
  - {name: push_dx, topic: desired_hand_pose, field: position.x, setpoint: true}
  - {name: push_dy, topic: desired_hand_pose, field: position.y, setpoint: true}

# Transition features phi(s): the contact force and the box relative to the hand.
features:
  - {state: force_z}
  - {diff: [box_x, hand_x]}
  - bias

labels: {topic: true_phase, type: std_msgs/msg/Int32}

model:
  n_phases: 3
  dynamics: b_only
  phase_names: [free, stiction, sliding]
