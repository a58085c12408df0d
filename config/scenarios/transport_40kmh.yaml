# yaml-language-server: $schema=../scenario.schema.json
# Road transport: a single lane change (one period of a 1/3 Hz steering sine, 45 deg at the
# steering wheel, about 3.5 m sideways) at 40 km/h with a loaded 14 t trailer on a dry road.
# Tractor-trailer combinations of this kind lose stability near 18 m/s (Crolla & Hales).
description: "Lane change at 40 km/h with a 14 t trailer on a dry road."
sensors: rtk_ins
actuators: typical
implement: trailer_14t
parameters:
  scenario.v_x_kmh: 40.0
  scenario.duration_s: 15.0
  maneuver.kind: sine
  maneuver.amplitude_deg: 45.0
  maneuver.frequency_hz: 0.3333333333333333
  maneuver.t_start_s: 2.0
  maneuver.t_end_s: 5.0
