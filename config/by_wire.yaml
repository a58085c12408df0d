# yaml-language-server: $schema=schema.json
# By-wire operation on a tractor: reference_node, estimator_node and controller_node on the
# wall clock, ticking every controller.period_s (100 Hz, typical of tractor buses) with the
# latest inputs, behind the safety gate (safety section). Start it with
#   tractor-hosm launch --by-wire --remap tractor/twist:=/your/topic ...
# (README, "Connect your tractor"). It is the paper scenario's file with the differences
# marked "by-wire"; a test keeps the two files from drifting apart.
/**:
  ros__parameters:
    vehicle:
      m_t_kg: 8639.7          # paper
      m_i_kg: 1956.8          # paper
      j_t_kgm2: 3392.4        # paper (far below m*l_f*l_r: kept as published)
      j_i_kgm2: 6018.9        # paper
      l_f_t_m: 1.7            # paper
      l_r_t_m: 1.2            # paper
      l_p_m: 2.1              # paper
      l_f_i_m: 3.62           # paper
      l_r_i_m: 0.1            # paper
      front_tire: {b: 16.0, c: 1.4, d_n: 55275.38}     # paper (D_f > D_r: kept as published)
      rear_tire: {b: 16.0, c: 1.5, d_n: 36850.28}      # paper
      implement_tire: {b: 16.0, c: 1.5, d_n: 18680.0}  # assumption: mu=1 x static axle load
    plant:
      model: perturbed        # paper: true parameters varied 7-10 % (set of doc/model.md §8)
      form: angle             # assumption: AFS takes a steer angle (steer-by-wire)
      steer_hold: zero_order  # by-wire: each bus sample of the driver's angle holds for a period
      max_step_s: 0.001       # assumption: RK4 substep <= 1 ms (doc/model.md §4)
    reference:
      front_tire: {b: 16.0, c: 1.4, d_n: 60000.0}      # paper
      rear_tire: {b: 16.0, c: 1.5, d_n: 40000.0}       # paper
    maneuver:
      kind: double_step       # paper
      amplitude_deg: 50.0     # paper ("50" read as steering-wheel degrees)
      steering_ratio: 16.0    # assumption
      rate_limit_deg_s: 400.0 # assumption (steering wheel)
      t_start_s: 1.0          # paper
      t_reverse_s: 12.5       # paper
      t_end_s: 25.0           # paper
    controller:
      mode: predictive        # by-wire: observer + predictive law (doc/model.md §11; the paper law needs ~1 kHz)
      period_s: 0.01          # by-wire: 100 Hz bus
      k_p_y: 10.0             # paper
      k_p_z: 10.0             # paper
      k_i_y: 8.0              # paper
      k_i_z: 5.0              # paper
      newton_steps: 2         # sampled law only (an integer)
      limits:
        afs_angle_max_deg: 10.0          # assumption
        afs_rate_max_deg_s: 60.0         # assumption
        yaw_moment_max_nm: 30000.0       # assumption
        yaw_moment_rate_max_nm_s: 300000.0  # assumption
    estimator:
      discretisation: implicit  # Acary-Brogliato implicit update (doc/model.md §7)
      lambda1_y: 3.97         # assumption: 1.5 sqrt(L_y), L_y = 7 m/s^3 >= measured sup|d delta_y/dt| = 6.1 (README "Choice of lambda")
      lambda2_y: 7.7          # assumption: 1.1 L_y
      lambda1_z: 3.0          # assumption: 1.5 sqrt(L_z), L_z = 4 rad/s^3 >= measured sup|d delta_z/dt| = 3.5
      lambda2_z: 4.4          # assumption: 1.1 L_z
    # by-wire: what the observer and the predictive law assume of the tractor: its sensors'
    # rates, noise, latency and bias (the rtk_ins preset, doc/conditions.md: dual-antenna RTK
    # GNSS/INS, MTi-1 class IMU) and its actuators' dead time and lag (the typical preset).
    # Set them to your tractor's; the observer reports sensors worse than this as degraded.
    sensors:
      tractor_v_x: {rate_hz: 20.0, noise_std: 0.03, latency_s: 0.02}     # by-wire: rtk_ins
      tractor_v_y: {rate_hz: 20.0, noise_std: 0.03, latency_s: 0.02}     # by-wire: rtk_ins
      implement_v_y: {rate_hz: 20.0, noise_std: 0.03, latency_s: 0.02}   # by-wire: rtk_ins
      tractor_yaw_rate: {rate_hz: 100.0, noise_std: 0.0012217304763960306, bias: 4.84813681109536e-05, latency_s: 0.01}    # by-wire: rtk_ins
      implement_yaw_rate: {rate_hz: 100.0, noise_std: 0.0012217304763960306, bias: 4.84813681109536e-05, latency_s: 0.01}  # by-wire: rtk_ins
      tractor_a_y: {rate_hz: 100.0, noise_std: 0.01176798, bias: 0.0002941995, latency_s: 0.01}  # by-wire: rtk_ins
      hitch_angle: {rate_hz: 100.0, noise_std: 0.0008726646259971648, quantum: 0.0017453292519943296}  # by-wire: rtk_ins
      road_wheel_angle: {rate_hz: 100.0, quantum: 0.0001090830782496456}  # by-wire: rtk_ins
    actuators:
      afs: {lag_s: 0.1, dead_time_s: 0.1, dead_band_deg: 0.05}   # by-wire: typical
      rtv: {lag_s: 0.1, dead_time_s: 0.1, dead_band_nm: 50.0}    # by-wire: typical
    scenario:
      v_x_kmh: 7.0            # paper
      duration_s: 35.0        # paper
    safety:                   # gate between the law and the by-wire actuators (core/safety.py)
      initial_request: engaged        # assumption: engages once every input is fresh for hold_s
      tractor_twist_timeout_s: 0.2    # assumption: 10 periods of a 50 Hz bus
      implement_twist_timeout_s: 0.2  # assumption
      hitch_angle_timeout_s: 0.2      # assumption
      road_wheel_angle_timeout_s: 0.2 # assumption
      reference_timeout_s: 0.2        # assumption
      estimate_timeout_s: 0.2         # assumption (gate: only where the law uses chi_2; the by-wire estimator restarts after this long without usable input)
      tractor_accel_timeout_s: 0.2    # assumption (gate: only where the law needs tractor/accel: predictive)
      latch_faults: 3                 # assumption: this many counted faults within latch_window_s latch the gate off
      latch_window_s: 30.0            # assumption
      health_clear_ratio: 0.75        # assumption: a degraded observer is consistent again below 0.75 x observer.health_limit
      hold_s: 0.5                     # assumption: inputs good this long before re-engaging
      min_speed_mps: 1.0              # assumption: disengage below 3.6 km/h (and reversing)
      speed_hysteresis_mps: 0.2       # assumption: re-engage at >= 1.2 m/s
      max_speed_mps: 12.5             # by-wire: 45 km/h, above the 7-40 km/h the predictive law is studied at (doc/study.md)
      v_x_min_mps: -15.0              # assumption: plausible range of measured v_x
      v_x_max_mps: 25.0               # assumption
      v_y_max_mps: 10.0               # assumption: plausible |v_y|
      yaw_rate_max_rps: 3.0           # assumption: plausible |yaw rate|
      hitch_angle_max_deg: 80.0       # assumption: plausible |hitch angle|
      road_wheel_angle_max_deg: 45.0  # assumption: plausible |road-wheel angle|
      estimate_y_max_mps2: 20.0       # assumption: plausible |chi_2,y|
      estimate_z_max_rps2: 20.0       # assumption: plausible |chi_2,z| (and the implement's |chi_2,i|)
      limits:                         # the gate's own limits (same values as controller.limits)
        afs_angle_max_deg: 10.0          # assumption
        afs_rate_max_deg_s: 60.0         # assumption
        yaw_moment_max_nm: 30000.0       # assumption
        yaw_moment_rate_max_nm_s: 300000.0  # assumption

# by-wire: each node acts on every bus sample with the latest inputs, on its own clock.
reference_node:
  ros__parameters:
    timing: by_wire
estimator_node:
  ros__parameters:
    timing: by_wire
controller_node:
  ros__parameters:
    timing: by_wire
