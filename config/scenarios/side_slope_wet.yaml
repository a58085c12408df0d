# yaml-language-server: $schema=../scenario.schema.json
# Field work along the contour of a 10 deg side slope (downhill to the right) on wet grass:
# the tires' peak forces at a third of the dry field's (wet grass about 0.2 against dry dirt
# about 0.6, Noon 1994). The tires carry m g sin(10 deg) uphill before any steering.
description: "Double step at 7 km/h along a 10 deg side slope on wet grass."
sensors: rtk_ins
actuators: typical
implement: paper_2t
parameters:
  terrain.slope_deg: 10.0
  terrain.downhill_heading_deg: -90.0
  terrain.friction_factor: 0.3333333333333333
