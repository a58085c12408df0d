# yaml-language-server: $schema=../scenario.schema.json
# Slow actuators (Autoware's sample vehicle: 0.27 s lag, 0.24 s dead time), every signal on a
# 50 Hz bus, GNSS velocities at 10 Hz with 0.1 s latency (ISOBUS guidance messages are sent
# every 100 ms, ISO 11783-7).
description: "Double step at 7 km/h with slow actuators, a 50 Hz bus and 10 Hz GNSS."
sensors: rtk_ins
actuators: slow
implement: paper_2t
parameters:
  sensors.tractor_v_x.rate_hz: 10.0
  sensors.tractor_v_x.latency_s: 0.1
  sensors.tractor_v_y.rate_hz: 10.0
  sensors.tractor_v_y.latency_s: 0.1
  sensors.implement_v_y.rate_hz: 10.0
  sensors.implement_v_y.latency_s: 0.1
  sensors.tractor_yaw_rate.rate_hz: 50.0
  sensors.tractor_yaw_rate.latency_s: 0.02
  sensors.implement_yaw_rate.rate_hz: 50.0
  sensors.implement_yaw_rate.latency_s: 0.02
  sensors.tractor_a_y.rate_hz: 50.0
  sensors.tractor_a_y.latency_s: 0.02
  sensors.hitch_angle.rate_hz: 50.0
  sensors.hitch_angle.latency_s: 0.02
  sensors.road_wheel_angle.rate_hz: 50.0
  sensors.road_wheel_angle.latency_s: 0.02
