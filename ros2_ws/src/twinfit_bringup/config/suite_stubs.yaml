# The twinfit suite on driver stubs: read by the launch-free runner (`ros2 run twinfit_ros suite`,
# `make up`, `make demo`) and by launch/twinfit_stubs.launch.py. Each process: name (unique; log file
# name), executable (twinfit_ros), optional params_file (relative to the working directory, else
# looked up in twinfit_bringup/config) and args (extra --ros-args arguments). Node names match the
# sections of the parameter files (config/planner.yaml, config/execution.yaml, recorder.yaml).
processes:
  - name: twinfit_planner
    executable: planner_node
    params_file: config/planner.yaml
  - name: fake_ur_left
    executable: fake_ur_driver
    params_file: config/execution.yaml
    args: ["-r", "__node:=fake_ur_left"]
  - name: fake_ur_right
    executable: fake_ur_driver
    params_file: config/execution.yaml
    args: ["-r", "__node:=fake_ur_right"]
  - name: fake_robotiq_left
    executable: fake_robotiq
    params_file: config/execution.yaml
    args: ["-r", "__node:=fake_robotiq_left"]
  - name: fake_robotiq_right
    executable: fake_robotiq
    params_file: config/execution.yaml
    args: ["-r", "__node:=fake_robotiq_right"]
  - name: trajectory_streamer
    executable: trajectory_streamer
    params_file: config/execution.yaml
    # the stubs share a loaded CPU with everything else here: tolerate joint states up to 1 s old
    # (config/execution.yaml keeps the real-cell 0.2 s); the gripper stubs hold no parts and close
    # fully, so their close is checked against the command
    args: ["-p", "stale_s:=1.0", "-p", "gripper_closes_on_part:=false"]
  - name: twinfit_recorder
    executable: recorder
    params_file: recorder.yaml
    role: recorder
