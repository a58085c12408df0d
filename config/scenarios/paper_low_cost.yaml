# yaml-language-server: $schema=../scenario.schema.json
# The paper's manoeuvre with a single-antenna RTK receiver and a low-cost MEMS IMU.
description: "The paper's double step at 7 km/h, measured by a single-antenna RTK receiver and a MEMS IMU, typical actuators."
sensors: low_cost
actuators: typical
implement: paper_2t
