# A real two-UR5e cell. The UR drivers need the robots' IPs; set them in docker/.env
# (LEFT_ROBOT_IP=..., RIGHT_ROBOT_IP=...) or on the command line.
# Host networking: the UR controllers connect back to the driver (reverse interface ports
# 50001-50004 per arm, distinct per arm in the launch file) and DDS discovery must reach RViz/Foxglove.
services:
  twinfit:
    build:
      context: ..
      dockerfile: docker/Dockerfile
    image: twinfit:jazzy
    network_mode: host
    ipc: host
    environment:
      - ROS_DOMAIN_ID=${ROS_DOMAIN_ID:-0}
      - RMW_IMPLEMENTATION=rmw_fastrtps_cpp
    volumes:
      - ../bags:/opt/twinfit/bags          # recorded MCAP bags stay on the host
      - ../config:/opt/twinfit/config:ro   # edit cell/planner config without rebuilding
    command: >
      ros2 launch twinfit_bringup twinfit_cell.launch.py
      left_robot_ip:=${LEFT_ROBOT_IP:?set LEFT_ROBOT_IP}
      right_robot_ip:=${RIGHT_ROBOT_IP:?set RIGHT_ROBOT_IP}
    restart: "no"
