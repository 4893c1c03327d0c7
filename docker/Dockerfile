# twinfit for a real two-UR5e cell: system ROS 2 Jazzy (apt) + the non-ROS Python deps.
#   docker build -f docker/Dockerfile -t twinfit:jazzy .
#   docker compose -f docker/compose.yaml up
FROM ros:jazzy

ARG DEBIAN_FRONTEND=noninteractive
# ROS packages the real cell needs beyond ros-core: UR driver, MCAP storage for
# `ros2 bag`, tf, message packages of our interfaces.
RUN apt-get update && apt-get install -y --no-install-recommends \
        git python3-pip python3-colcon-common-extensions \
        ros-jazzy-ur-robot-driver ros-jazzy-ur-description \
        ros-jazzy-rosbag2-storage-mcap ros-jazzy-tf2-ros \
        ros-jazzy-trajectory-msgs ros-jazzy-visualization-msgs ros-jazzy-control-msgs \
    && rm -rf /var/lib/apt/lists/*

# Robotiq 2F-85 driver (PickNikRobotics/ros2_robotiq_gripper): no Jazzy binary release,
# its main branch builds on Jazzy. Built as an underlay workspace.
ARG ROBOTIQ_REF=main
RUN mkdir -p /opt/robotiq_ws/src && cd /opt/robotiq_ws/src \
    && git clone --depth 1 -b "${ROBOTIQ_REF}" https://github.com/PickNikRobotics/ros2_robotiq_gripper.git \
    && git clone --depth 1 https://github.com/tylerjw/serial.git -b ros2 \
    && apt-get update && rosdep update --rosdistro jazzy \
    && rosdep install -y --from-paths /opt/robotiq_ws/src --ignore-src --rosdistro jazzy \
    && rm -rf /var/lib/apt/lists/* \
    && . /opt/ros/jazzy/setup.sh && cd /opt/robotiq_ws \
    && colcon build --event-handlers console_cohesion- && rm -rf build log

WORKDIR /opt/twinfit
COPY requirements/ requirements/
# Non-ROS Python dependencies, our libraries at the versions pinned for the wheel workspace.
# numpy stays at the system version: the apt ROS message packages are compiled against it.
# Ubuntu 24.04 marks the system Python externally managed; this image is single-purpose.
RUN python3 -c "import numpy; print('numpy==' + numpy.__version__)" > /tmp/system-numpy.txt \
    && grep -E '^(pin|coal|trimesh|ruckig|mcap|mcap-ros2-support|rosbags|numba|llvmlite)==' requirements/constraints.txt \
       >> /tmp/system-numpy.txt \
    && pip3 install --no-cache-dir --break-system-packages --ignore-installed \
        -c /tmp/system-numpy.txt -r requirements/python.txt

COPY ros2_ws/src ros2_ws/src
COPY config/ config/
COPY scripts/underlay_has.sh scripts/
# apt's ros-jazzy-tf2-ros brings tf2_msgs: the workspace's stand-in copy is then not built
RUN . /opt/ros/jazzy/setup.sh && . /opt/robotiq_ws/install/setup.sh \
    && skip="" && if sh scripts/underlay_has.sh tf2_msgs; then skip="--packages-skip tf2_msgs"; fi \
    && cd ros2_ws && colcon build $skip --event-handlers console_cohesion- \
    && rm -rf build log

# Every shell (and the entrypoint) sees ROS, the workspace and the CLI.
RUN printf '%s\n' 'source /opt/ros/jazzy/setup.bash' 'source /opt/robotiq_ws/install/setup.bash' \
        'source /opt/twinfit/ros2_ws/install/setup.bash' \
        >> /etc/bash.bashrc
COPY docker/entrypoint.sh /entrypoint.sh
ENV TWINFIT_ROOT=/opt/twinfit
ENTRYPOINT ["/entrypoint.sh"]
CMD ["ros2", "launch", "twinfit_bringup", "twinfit_cell.launch.py"]
