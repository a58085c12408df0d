# yaml-language-server: $schema=../scenario.schema.json
# The paper's world: double-step steer at 7 km/h, the paper's 2 t implement, flat dry ground,
# exact instantaneous measurements and actuators. Equal to double_step.yaml alone (a test
# keeps it so).
description: "The paper's double step at 7 km/h: exact sensors and actuators, flat dry ground."
sensors: ideal
actuators: ideal
implement: paper_2t
