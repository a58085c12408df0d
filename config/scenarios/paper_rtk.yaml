# yaml-language-server: $schema=../scenario.schema.json
# The paper's manoeuvre on a real tractor with a dual-antenna RTK GNSS/INS and typical
# steer-by-wire and torque-vectoring actuators (presets in doc/conditions.md).
description: "The paper's double step at 7 km/h, measured by an RTK GNSS/INS, typical actuators."
sensors: rtk_ins
actuators: typical
implement: paper_2t
