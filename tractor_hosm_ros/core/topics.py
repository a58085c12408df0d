"""The graph's topics: relative names (remap with ``--ros-args -r old:=new``) and types.

ROS-free, so the nodes, the launcher's run logger, the recorder and the bag reader share one
list. Units and fields of each topic are in ``doc/graph.md``. The by-wire topics carry what
the tractor measures and what the controller commands; ``ground_truth/*`` and ``odom`` carry
the simulator's truth, which the nodes under test never read.
"""

from __future__ import annotations

# --- what the tractor measures (simulated: sensors of doc/model.md §9) ---------------------
TRACTOR_TWIST = 'tractor/twist'  # TwistStamped: v_x, v_y, yaw rate
TRACTOR_ACCEL = 'tractor/accel'  # AccelStamped: lateral specific force (linear.y)
IMPLEMENT_TWIST = 'implement/twist'  # TwistStamped: implement v_x, v_y, yaw rate
HITCH_ANGLE = 'hitch_angle'  # Float64, rad
ROAD_WHEEL = 'driver/road_wheel_angle'  # Float64, rad (δ_d, measured)
STEER_WHEEL = 'driver/steering_wheel_angle'  # Float64, rad (the driver's hands)
# --- the controller's chain --------------------------------------------------------------
REFERENCE_TWIST = 'reference/twist'  # TwistStamped: v_y,ref, yaw rate ref
REFERENCE_ACCEL = 'reference/accel'  # AccelStamped: ṙ
ESTIMATE_CHI1 = 'estimator/chi1'  # TwistStamped: χ₁ (≈ e) per channel
ESTIMATE_CHI2 = 'estimator/chi2'  # AccelStamped: χ₂ (≈ δ) per channel
ESTIMATE_STATE = 'estimator/tractor_twist'  # TwistStamped: observer's v_x (filtered), v_y, ω
ESTIMATE_SIGMA = 'estimator/chi2_std'  # AccelStamped: std of χ₂ (observer)
AFS_ANGLE_CMD = 'afs/steer_angle_cmd'  # Float64, rad (δ_c)
RTV_MOMENT_CMD = 'rtv/yaw_moment_cmd'  # Float64, N m (M_z)
AFS_FORCE = 'afs/lateral_force'  # Float64, N (applied Δ_f)
TRACKING_ERROR = 'controller/tracking_error'  # TwistStamped: e_y (linear.y), e_z (angular.z)
NOMINAL_RATE = 'controller/nominal_error_rate'  # AccelStamped: ν for the estimator
RUN_CONFIG = 'controller/config'  # String: the run's configuration (YAML)
ENGAGED = 'controller/engaged'  # Bool (latched): corrections applied
COMMAND_STAMPED = 'controller/command_stamped'  # Vector3Stamped: the commands with their time
# --- the simulator's truth ---------------------------------------------------------------
ODOM = 'odom'  # Odometry: true pose (field) and twist
DELTA_TRUE = 'ground_truth/delta'  # AccelStamped: δ_y (linear.y), δ_z (angular.z)
TRUE_ROAD_WHEEL = 'ground_truth/road_wheel_angle'  # Float64, rad: the driver's true δ_d
TRUE_IMPLEMENT = 'ground_truth/implement_twist'  # TwistStamped: true implement motion
TRUE_HITCH = 'ground_truth/hitch_angle'  # Float64, rad: true θ
TRUE_ACTUATORS = 'ground_truth/actuators'  # Vector3Stamped: applied x δ_c (rad), z M_z (N m)
TRUE_CONDITIONS = 'ground_truth/conditions'  # Vector3Stamped: x slope (rad), y friction, z a_y
TRUE_REFERENCE = 'ground_truth/reference'  # TwistStamped: ideal tractor of the true inputs
# Vector3Stamped: estimate - truth of x v_y, z yaw rate
TRUE_ESTIMATE_ERROR = 'ground_truth/estimate_error'
CLOCK = '/clock'
DIAGNOSTICS = '/diagnostics'

TWIST, ACCEL, FLOAT64, VECTOR3 = (
    'geometry_msgs/msg/TwistStamped',
    'geometry_msgs/msg/AccelStamped',
    'std_msgs/msg/Float64',
    'geometry_msgs/msg/Vector3Stamped',
)
# Type of every topic the graph publishes (the recorder subscribes before publishers exist).
TOPIC_TYPES: dict[str, str] = {
    CLOCK: 'rosgraph_msgs/msg/Clock',
    TRACTOR_TWIST: TWIST,
    TRACTOR_ACCEL: ACCEL,
    IMPLEMENT_TWIST: TWIST,
    HITCH_ANGLE: FLOAT64,
    STEER_WHEEL: FLOAT64,
    ROAD_WHEEL: FLOAT64,
    REFERENCE_TWIST: TWIST,
    REFERENCE_ACCEL: ACCEL,
    ESTIMATE_CHI1: TWIST,
    ESTIMATE_CHI2: ACCEL,
    ESTIMATE_STATE: TWIST,
    ESTIMATE_SIGMA: ACCEL,
    AFS_ANGLE_CMD: FLOAT64,
    RTV_MOMENT_CMD: FLOAT64,
    AFS_FORCE: FLOAT64,
    TRACKING_ERROR: TWIST,
    NOMINAL_RATE: ACCEL,
    RUN_CONFIG: 'std_msgs/msg/String',
    ENGAGED: 'std_msgs/msg/Bool',
    COMMAND_STAMPED: VECTOR3,
    ODOM: 'nav_msgs/msg/Odometry',
    DELTA_TRUE: ACCEL,
    TRUE_ROAD_WHEEL: FLOAT64,
    TRUE_IMPLEMENT: TWIST,
    TRUE_HITCH: FLOAT64,
    TRUE_ACTUATORS: VECTOR3,
    TRUE_CONDITIONS: VECTOR3,
    TRUE_REFERENCE: TWIST,
    TRUE_ESTIMATE_ERROR: VECTOR3,
}
