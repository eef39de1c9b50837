# rvd on ROS 2 Jazzy: one container per node, talking DDS over the compose network.
#   docker compose -f docker/compose.yaml --profile adaptive up   # default controller
#   docker compose -f docker/compose.yaml --profile pd up         # swapped-in PD controller
#   RVD_SECURITY=true docker compose ... up                       # DDS-Security (SROS2): see README.md
# Exactly one controller profile at a time: both controllers answer /rvd/relative/estimate (the graph
# guard of every node accepts either as the controller; one profile at a time keeps it to one).
# The services are the processes of rvd.system.description.RunDescription(controller=..., record=True,
# recorder_placement="standalone", view=True, view_placement="standalone") (tests/test_docker_files.py checks
# them against it). See docker/README.md.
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
  volumes:
    - keystore:/keystore       # the SROS2 keystore (made by the keystore service)
  depends_on:
    keystore: {condition: service_completed_successfully}
  environment:
    # One domain for all services; override with `ROS_DOMAIN_ID=7 docker compose ...`.
    ROS_DOMAIN_ID: "${ROS_DOMAIN_ID:-42}"
    # Containers are separate hosts on the compose bridge network: discover over the subnet.
    # (Host networking instead: see README; then LOCALHOST keeps DDS on the machine.)
    ROS_AUTOMATIC_DISCOVERY_RANGE: SUBNET
    # No shared memory between containers (each has its own /dev/shm): UDP only.
    FASTDDS_BUILTIN_TRANSPORTS: UDPv4
    # DDS-Security, one setting: RVD_SECURITY=true authenticates, encrypts and enforces security/policy.xml.
    ROS_SECURITY_ENABLE: "${RVD_SECURITY:-false}"
    ROS_SECURITY_STRATEGY: Enforce
    ROS_SECURITY_KEYSTORE: /keystore

services:
  keystore:                    # one-shot: the keystore, one enclave per node, permissions from the policy
    image: rvd:jazzy
    build: {context: .., dockerfile: docker/Dockerfile}
    volumes: [keystore:/keystore]
    command: >-
      bash -c 'test -d /keystore/enclaves/rvd ||
      ros2 security generate_artifacts -k /keystore -p /ws/docker/security/policy.xml'

  plant_sim:                   # the clock source: runs on wall time, publishes /clock; with it, the 3D scene
    <<: *ros
    command: >-
      ros2 run rvd_ros compose plant_sim scene_publisher --ros-args --enclave /rvd/plant_sim
      --params-file /ws/ros2_ws/install/rvd_ros/share/rvd_ros/config/scenario.yaml
      -p graph_guard.controller:=[adaptive_controller,pd_controller]
      -p plant_sim:wait_for_subscribers:=2
    depends_on:
      keystore: {condition: service_completed_successfully}
      state_estimator: {condition: service_started}
      bag_recorder: {condition: service_started}
      live_view: {condition: service_started}

  state_estimator:
    <<: *ros
    command: >-
      ros2 run rvd_ros state_estimator --ros-args --enclave /rvd/state_estimator
      --params-file /ws/ros2_ws/install/rvd_ros/share/rvd_ros/config/scenario.yaml
      -p state_estimator:graph_guard.controller:=[adaptive_controller,pd_controller]
      -p use_sim_time:=true

  bag_recorder:
    <<: *ros
    command: >-
      ros2 run rvd_ros bag_recorder --ros-args --enclave /rvd/bag_recorder
      --params-file /ws/ros2_ws/install/rvd_ros/share/rvd_ros/config/scenario.yaml
      -p bag_recorder:graph_guard.controller:=[adaptive_controller,pd_controller]
      -p use_sim_time:=true
    volumes:
      - keystore:/keystore
      - ../runs:/ws/runs       # bags land in the repository's runs/ on the host

  live_view:                   # Foxglove WebSocket server: open ws://127.0.0.1:8765 on the host
    <<: *ros
    command: >-
      ros2 run rvd_ros live_view --ros-args --enclave /rvd/live_view
      --params-file /ws/ros2_ws/install/rvd_ros/share/rvd_ros/config/scenario.yaml
      -p live_view:graph_guard.controller:=[adaptive_controller,pd_controller]
      -p live_view:address:=0.0.0.0
    ports:
      # 0.0.0.0 inside the container is what a port mapping needs; the host side stays on 127.0.0.1.
      # Writing "8765:8765" instead would expose the view (unauthenticated) to the host's network.
      - "127.0.0.1:8765:8765"

  adaptive_controller:
    <<: *ros
    profiles: [adaptive]
    command: >-
      ros2 run rvd_ros adaptive_controller --ros-args --enclave /rvd/adaptive_controller
      --params-file /ws/ros2_ws/install/rvd_ros/share/rvd_ros/config/scenario.yaml
      -p adaptive_controller:graph_guard.controller:=[adaptive_controller,pd_controller]
      -p use_sim_time:=true

  pd_controller:
    <<: *ros
    profiles: [pd]
    command: >-
      ros2 run rvd_example_pd pd_controller --ros-args --enclave /rvd/pd_controller
      --params-file /ws/ros2_ws/install/rvd_example_pd/share/rvd_example_pd/config/pd.yaml
      -p use_sim_time:=true

networks:
  rosnet:
    driver: bridge

volumes:
  keystore:
