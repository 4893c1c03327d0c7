# A gripper command at a time of the trajectory.
string ARM_LEFT="left"
string ARM_RIGHT="right"
string arm
float64 position          # robotiq_85_left_knuckle_joint, rad: 0 open, ~0.79 closed
builtin_interfaces/Duration time_from_start
