<?xml version="1.0" encoding="UTF-8"?>
<!--
  SROS2 access-control policy of an rvd run (DDS-Security: one enclave per process, permissions per
  topic and service). docker/compose.yaml turns it into a keystore with
      ros2 security generate_artifacts -k /keystore -p /ws/docker/security/policy.xml
  and starts every node with its enclave (ros2 run ... - -ros-args - -enclave /rvd/<node>) when
  RVD_SECURITY=true. What it grants, in short: only the controllers publish /rvd/wrench_cmd, only
  the plant publishes /clock, the target and the truth, only the plant's process (its enclave, with the
  composed scene_publisher) the scene /rvd/scene, only the estimator the estimate; live_view publishes nothing; every
  node has the ROS graph's own topics and services (rosout, parameters, type descriptions).
  tests/test_docker_files.py checks it against docs/interfaces.md. Topic names are absolute.
-->
<policy version="0.2.0">
  <enclaves>
    <enclave path="/rvd/plant_sim">
      <profiles>
        <profile ns="/" node="plant_sim">
          <topics publish="ALLOW">
            <topic>/clock</topic>
            <topic>/rvd/target/odom</topic>
            <topic>/rvd/relative/truth</topic>
            <topic>/rvd/plant/status</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/rvd/wrench_cmd</topic>
            <topic>/rvd/controller/status</topic>
            <topic>/rvd/estimator/status</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
        <profile ns="/" node="scene_publisher">
          <topics publish="ALLOW">
            <topic>/rvd/scene</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
        <profile ns="/" node="scene_publisher_io">
          <topics subscribe="ALLOW">
            <topic>/rvd/relative/truth</topic>
            <topic>/rvd/wrench_cmd</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/rvd/state_estimator">
      <profiles>
        <profile ns="/" node="state_estimator">
          <topics publish="ALLOW">
            <topic>/rvd/relative/estimate</topic>
            <topic>/rvd/estimator/status</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/rvd/relative/truth</topic>
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/reset</service>
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/rvd/adaptive_controller">
      <profiles>
        <profile ns="/" node="adaptive_controller">
          <topics publish="ALLOW">
            <topic>/rvd/wrench_cmd</topic>
            <topic>/rvd/controller/status</topic>
            <topic>~/transition_event</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/rvd/relative/estimate</topic>
            <topic>/rvd/target/odom</topic>
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/enable</service>
            <service>~/reset</service>
            <service>~/change_state</service>
            <service>~/get_state</service>
            <service>~/get_available_states</service>
            <service>~/get_available_transitions</service>
            <service>~/get_transition_graph</service>
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/rvd/pd_controller">
      <profiles>
        <profile ns="/" node="pd_controller">
          <topics publish="ALLOW">
            <topic>/rvd/wrench_cmd</topic>
            <topic>/rvd/controller/status</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/rvd/relative/estimate</topic>
            <topic>/rvd/target/odom</topic>
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/rvd/bag_recorder">
      <profiles>
        <profile ns="/" node="bag_recorder">
          <topics publish="ALLOW">
            <topic>/rvd/recorder/status</topic>
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
        <profile ns="/" node="bag_recorder_io">
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/rvd/*</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/rvd/live_view">
      <profiles>
        <profile ns="/" node="live_view">
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
            <service>~/get_type_description</service>
          </services>
        </profile>
        <profile ns="/" node="live_view_io">
          <topics subscribe="ALLOW">
            <topic>/clock</topic>
            <topic>/rvd/*</topic>
          </topics>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
