# rvd on a normal ROS 2 Jazzy install (Ubuntu 24.04, Python 3.12).
# ROS comes from apt (the ros:jazzy image has rclpy, ros2cli, rosbag2, common_interfaces and
# colcon); the scientific stack from apt; the remaining pins of pyproject.toml from pip.
# Build from the repository root:  docker compose -f docker/compose.yaml build
FROM ros:jazzy

ARG DEBIAN_FRONTEND=noninteractive
RUN apt-get update \
 && apt-get install -y --no-install-recommends \
        python3-pip python3-numpy python3-scipy python3-yaml python3-matplotlib \
        python3-colcon-common-extensions ros-jazzy-sros2 \
 && rm -rf /var/lib/apt/lists/*

# Same versions as pyproject.toml (numba 0.68.1 accepts the apt numpy, >= 1.22).
RUN pip3 install --no-cache-dir --break-system-packages \
        numba==0.68.1 mcap==1.6.0 mcap-ros2-support==0.6.0 zstandard==0.26.0 lz4==4.4.5 tqdm==4.70.1 \
        pyarrow==26.0.1 dask==2026.11.0 distributed==2026.11.0

# Only what the image needs (no .venv, no local build/, install/, log/, runs/).
WORKDIR /ws
COPY pyproject.toml README.md /ws/
COPY src /ws/src
COPY ros2_ws/src /ws/ros2_ws/src
COPY docker/security /ws/docker/security

# The ROS-free library; its dependencies are the apt/pip packages above.
RUN pip3 install --no-cache-dir --break-system-packages --no-deps /ws

# The ROS packages (rvd_ros, rvd_example_pd) into /ws/ros2_ws/install.
RUN . /opt/ros/jazzy/setup.sh \
 && cd /ws/ros2_ws \
 && colcon build --event-handlers console_direct- \
 && rm -rf build log

# Entrypoint: the ROS underlay, then the workspace overlay, then the command.
RUN printf '%s\n' '#!/bin/bash' 'set -e' \
        'source /opt/ros/jazzy/setup.bash' \
        'source /ws/ros2_ws/install/setup.bash' \
        'exec "$@"' > /rvd_entrypoint.sh \
 && chmod +x /rvd_entrypoint.sh

RUN mkdir -p /ws/runs
ENV ROS_DOMAIN_ID=42 \
    ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET \
    FASTDDS_BUILTIN_TRANSPORTS=UDPv4
ENTRYPOINT ["/rvd_entrypoint.sh"]
CMD ["bash"]
