# yaml-language-server: $schema=../scenario.schema.json
# The friction falls to a third in the middle of the first steering step (at 6 s, a wet
# patch to the end of the run), at 7 km/h on flat ground.
description: "Double step at 7 km/h; friction falls to a third at 6 s."
sensors: rtk_ins
actuators: typical
implement: paper_2t
parameters:
  terrain.patch_along: time
  terrain.patch_start: 6.0
  terrain.patch_end: 1.0e6
  terrain.patch_friction_factor: 0.3333333333333333
