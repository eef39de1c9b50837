# rvd on ROS 2 Jazzy: one container per node, talking DDS over the compose network.
#   docker compose -f docker/compose.yaml --profile adaptive up   # default controller
#   docker compose -f docker/compose.yaml --profile pd up         # swapped-in PD controller
# Exactly one controller profile at a time: both controllers answer /rvd/relative/estimate.
# See docker/README.md.
name: rvd

x-ros: &ros
  image: rvd:jazzy
  build:                       # one image for every service (BuildKit builds it once)
    context: ..
    dockerfile: docker/Dockerfile
  init: true
  stop_signal: SIGINT          # rclpy shuts down cleanly; the recorder closes its bag
  stop_grace_period: 15s
  working_dir: /ws
  networks: [rosnet]
  environment:
    # One domain for all services; override with `ROS_DOMAIN_ID=7 docker compose ...`.
    ROS_DOMAIN_ID: "${ROS_DOMAIN_ID:-42}"
    # Containers are separate hosts on the compose bridge network: discover over the subnet.
    # (Host networking instead: see README; then LOCALHOST keeps DDS on the machine.)
    ROS_AUTOMATIC_DISCOVERY_RANGE: SUBNET
    # No shared memory between containers (each has its own /dev/shm): UDP only.
    FASTDDS_BUILTIN_TRANSPORTS: UDPv4

services:
  plant_sim:                   # the clock source: runs on wall time, publishes /clock
    <<: *ros
    command: >-
      ros2 run rvd_ros plant_sim --ros-args
      --params-file /ws/ros2_ws/install/rvd_ros/share/rvd_ros/config/scenario.yaml
      -p plant_sim:wait_for_subscribers:=1
    depends_on: [state_estimator, bag_recorder]

  state_estimator:
    <<: *ros
    command: >-
      ros2 run rvd_ros state_estimator --ros-args
      --params-file /ws/ros2_ws/install/rvd_ros/share/rvd_ros/config/scenario.yaml
      -p use_sim_time:=true

  bag_recorder:
    <<: *ros
    command: >-
      ros2 run rvd_ros bag_recorder --ros-args
      --params-file /ws/ros2_ws/install/rvd_ros/share/rvd_ros/config/scenario.yaml
      -p use_sim_time:=true
    volumes:
      - ../runs:/ws/runs       # bags land in the repository's runs/ on the host

  adaptive_controller:
    <<: *ros
    profiles: [adaptive]
    command: >-
      ros2 run rvd_ros adaptive_controller --ros-args
      --params-file /ws/ros2_ws/install/rvd_ros/share/rvd_ros/config/scenario.yaml
      -p use_sim_time:=true

  pd_controller:
    <<: *ros
    profiles: [pd]
    command: >-
      ros2 run rvd_example_pd pd_controller --ros-args
      --params-file /ws/ros2_ws/install/rvd_example_pd/share/rvd_example_pd/config/pd.yaml
      -p use_sim_time:=true

networks:
  rosnet:
    driver: bridge
