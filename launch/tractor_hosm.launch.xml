<?xml version="1.0"?>
<!--
  The node graph of tractor_hosm_ros for `ros2 launch tractor_hosm_ros tractor_hosm.launch.xml`:
  the same nodes, parameters, remappings and modes as `tractor-hosm launch` (doc/graph.md),
  without the launcher's own observers (no per-tick rows, no metrics at the end: record the
  run with recorder_node and analyse the bag).

    simulated (default)  sim_node in lockstep on the simulated clock, steer_node,
                         reference_node, estimator_node, controller_node; ends with the
                         scenario (sim_node exits, the others keep running: Ctrl-C)
    by_wire:=true        reference_node, estimator_node and controller_node on the wall clock,
                         behind the safety gate, against a tractor's topics (map them with
                         tractor_twist:=... and the other input arguments)
    foxglove:=true       also foxglove_node: every topic live on ws://127.0.0.1:8765
    estimator:=false     for a law without estimator (controller.mode none, pi or sampled in
                         the parameter file)

  A test reads this file and compares it with the node registry and with what the launcher
  starts, so the two cannot drift.
-->
<launch>
  <arg name="by_wire" default="false"
       description="true: tractor operation (by wire, wall clock); false: the simulated graph"/>
  <arg name="config" default="$(find-pkg-share tractor_hosm_ros)/config/double_step.yaml"
       description="parameter file of the simulated graph (the paper scenario)"/>
  <arg name="by_wire_config" default="$(find-pkg-share tractor_hosm_ros)/config/by_wire.yaml"
       description="parameter file of by-wire operation"/>
  <arg name="estimator" default="true"
       description="start estimator_node (the hosm and predictive laws need it)"/>
  <arg name="foxglove" default="false" description="also serve every topic to Foxglove"/>
  <arg name="foxglove_port" default="8765" description="TCP port of the Foxglove server"/>
  <arg name="foxglove_host" default="127.0.0.1"
       description="address of the Foxglove server (127.0.0.1: this machine only)"/>
  <!-- by wire: the tractor's topics (doc/by_wire.md, topic contract) -->
  <arg name="tractor_twist" default="tractor/twist" description="tractor's measured twist"/>
  <arg name="implement_twist" default="implement/twist"
       description="implement's measured twist"/>
  <arg name="hitch_angle" default="hitch_angle" description="measured hitch angle (rad)"/>
  <arg name="road_wheel_angle" default="driver/road_wheel_angle"
       description="driver's road-wheel angle (rad)"/>
  <arg name="tractor_accel" default="tractor/accel"
       description="tractor's lateral specific force (predictive law)"/>

  <group unless="$(var by_wire)">
    <node pkg="tractor_hosm_ros" exec="steer_node" name="steer_node" output="screen">
      <param from="$(var config)"/>
      <param name="use_sim_time" value="true"/>
    </node>
    <node pkg="tractor_hosm_ros" exec="reference_node" name="reference_node" output="screen">
      <param from="$(var config)"/>
      <param name="use_sim_time" value="true"/>
    </node>
    <node pkg="tractor_hosm_ros" exec="estimator_node" name="estimator_node" output="screen"
          if="$(var estimator)">
      <param from="$(var config)"/>
      <param name="use_sim_time" value="true"/>
    </node>
    <node pkg="tractor_hosm_ros" exec="controller_node" name="controller_node"
          output="screen">
      <param from="$(var config)"/>
      <param name="use_sim_time" value="true"/>
    </node>
    <!-- sim_node waits until every reader of tractor/twist has matched: controller,
         reference and estimator (the Foxglove bridge subscribes only for a client) -->
    <node pkg="tractor_hosm_ros" exec="sim_node" name="sim_node" output="screen">
      <param from="$(var config)"/>
      <param name="mode" value="lockstep"/>
      <param name="rate_factor" value="1.0"/>
      <param name="min_tractor_subscribers"
             value="$(eval &quot;2 + int('$(var estimator)' == 'true')&quot;)"/>
      <param name="observed" value="false"/>
    </node>
  </group>

  <group if="$(var by_wire)">
    <node pkg="tractor_hosm_ros" exec="reference_node" name="reference_node" output="screen">
      <param from="$(var by_wire_config)"/>
      <param name="use_sim_time" value="false"/>
      <param name="timing" value="by_wire"/>
      <remap from="tractor/twist" to="$(var tractor_twist)"/>
      <remap from="implement/twist" to="$(var implement_twist)"/>
      <remap from="hitch_angle" to="$(var hitch_angle)"/>
      <remap from="driver/road_wheel_angle" to="$(var road_wheel_angle)"/>
      <remap from="tractor/accel" to="$(var tractor_accel)"/>
    </node>
    <node pkg="tractor_hosm_ros" exec="estimator_node" name="estimator_node" output="screen"
          if="$(var estimator)">
      <param from="$(var by_wire_config)"/>
      <param name="use_sim_time" value="false"/>
      <param name="timing" value="by_wire"/>
      <remap from="tractor/twist" to="$(var tractor_twist)"/>
      <remap from="implement/twist" to="$(var implement_twist)"/>
      <remap from="hitch_angle" to="$(var hitch_angle)"/>
      <remap from="driver/road_wheel_angle" to="$(var road_wheel_angle)"/>
      <remap from="tractor/accel" to="$(var tractor_accel)"/>
    </node>
    <node pkg="tractor_hosm_ros" exec="controller_node" name="controller_node"
          output="screen">
      <param from="$(var by_wire_config)"/>
      <param name="use_sim_time" value="false"/>
      <param name="timing" value="by_wire"/>
      <remap from="tractor/twist" to="$(var tractor_twist)"/>
      <remap from="implement/twist" to="$(var implement_twist)"/>
      <remap from="hitch_angle" to="$(var hitch_angle)"/>
      <remap from="driver/road_wheel_angle" to="$(var road_wheel_angle)"/>
      <remap from="tractor/accel" to="$(var tractor_accel)"/>
    </node>
  </group>

  <node pkg="tractor_hosm_ros" exec="foxglove_node" name="foxglove_node" output="screen"
        if="$(var foxglove)">
    <param name="host" value="$(var foxglove_host)"/>
    <param name="port" value="$(var foxglove_port)"/>
    <param name="sim_time" value="$(eval &quot;'$(var by_wire)' != 'true'&quot;)"/>
  </node>
</launch>
