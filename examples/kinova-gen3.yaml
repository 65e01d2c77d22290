# `recovlm robot-server --kinova examples/kinova-gen3.yaml --workspace 0.30,-0.30,0.02,0.75,0.30,0.40
#   --elements goal_area,target_marker`
# The password is read from $KINOVA_PASSWORD (never from this file).
ip: 192.168.1.10
port: 10000
username: admin
password_env: KINOVA_PASSWORD
cameras:
  top:  {serial: "851112062064", width: 640, height: 480}   # the release's top camera
  side: {serial: "238222073605", width: 640, height: 480}   # the release's left side camera
# ready pose, degrees per joint (null: the arm's own "Home" action)
home_joints_deg: null
rotate_joint: 0          # the release turns joint 0 (the base); 6 turns the wrist instead
speed_mps: 0.05          # Cartesian speed limit of every move
rotation_speed_dps: 15
action_timeout_s: 20     # the release's TIMEOUT_DURATION
gripper_closed: 1.0
