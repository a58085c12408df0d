"""The layouts of the kernels' flat arrays: the index of every value (pure constants).

- a plant: :data:`PLANT_SIZE` floats, ``N⁻¹`` row by row, geometry, tyres, masses, ``G``,
  ``G⁻¹`` (:meth:`.plant.PlantModel.constants`);
- the reference model: :data:`REF_SIZE` floats (:meth:`.reference.ReferenceModel.constants`);
- the law and the estimator: :data:`LAW_SIZE` floats; a run's scalars: :data:`RUN_SIZE`;
- the state of one vehicle between blocks of ticks: :data:`STATE_SIZE` floats;
- the sensors (one row per channel) and actuators (afs, rtv): parameters and states;
- the running sums of the metrics: :data:`ACC_SIZE` floats.
"""

# --- plant layout ------------------------------------------------------------------------
P_N = 0  # N = M⁻¹, 9 entries row by row
P_LF, P_LR, P_LP, P_LFI, P_LI = 9, 10, 11, 12, 13
P_TIRES = 14  # bf, cf, df, br, cr, dr, bi, ci, di
P_NEG_M, P_MT, P_MI = 23, 24, 25
P_G = 26  # G = N₁₂ B, 4 entries
P_GINV = 30  # G⁻¹, 4 entries
PLANT_SIZE = 34

# --- reference layout --------------------------------------------------------------------
R_LF, R_LR, R_MT, R_JT, R_TIRES = 0, 1, 2, 3, 4  # tyres: bf, cf, df, br, cr, dr
REF_SIZE = 10

# --- law and estimator layout -------------------------------------------------------------
MODE_NONE, MODE_PI, MODE_HOSM, MODE_SAMPLED = 0, 1, 2, 3
L_MODE, L_KPY, L_KIY, L_KPZ, L_KIZ = 0, 1, 2, 3, 4
L_AFS_MAX, L_AFS_STEP, L_MZ_MAX, L_MZ_STEP = 5, 6, 7, 8
L_TB, L_TC, L_TD, L_TAMAX = 9, 10, 11, 12  # the nominal front tyre
L_FORCE_FORM = 13
L_L1Y, L_L2Y, L_L1Z, L_L2Z, L_IMPLICIT = 14, 15, 16, 17, 18
L_NEWTON = 19  # the sampled law's Newton steps
LAW_SIZE = 20

# --- run layout (scalars of a run) ---------------------------------------------------------
U_H, U_NSUB, U_MAX_STEP, U_FIRST_ORDER, U_SPEED_A, U_EXACT_REF, U_VX0, U_T_SETTLE = range(8)
U_MAX_V_Y, U_MAX_YAW_RATE, U_MAX_HITCH = 8, 9, 10  # the model's validity (.simulate)
U_SENSORS_IDEAL, U_ACTUATORS_IDEAL = 11, 12
RUN_SIZE = 13

# --- the field per plant substep of a block: (ticks, 4, n_sub) -------------------------------
F_VX, F_MU, F_GS, F_DOWN = range(4)
FIELD_ROWS = 4

# --- the actuators' outputs per substep of a period: (3, n_sub) --------------------------------
O_FORCE, O_MOMENT, O_ANGLE = range(3)
OUTPUT_ROWS = 3

# --- state between blocks -------------------------------------------------------------------
S_X = 0  # plant state, 7
S_R = 7  # the controller's reference, 2
S_RT = 9  # the ideal tractor of the true inputs, 2
S_VF, S_VF_SET = 11, 12  # the reference's speed filter
S_CHI = 13  # chi1_y, chi2_y, chi1_z, chi2_z
S_EST_SET = 17
S_NU = 18  # ν of the last tick, 2
S_I = 20  # integrators, 2
S_DC, S_MZ = 22, 23  # the limiter's last outputs
S_PREV = 24  # applied δ_c, Δ_f, M_z of the last substep
S_DD_END = 27  # the driver's angle at the end of the last tick
S_VX_PREV, S_VX_PREV_SET = 28, 29
S_LAST_DD, S_LAST_DD_SET = 30, 31
S_AFS_CMD = 32  # δ_c (angle form) or Δ_f (force form) of the last tick
S_SAMPLED = 33  # the sampled law's last tick: v_y, ω_t, ω_i, θ, v_x, δ_d, afs, M_z
S_SAMPLED_SET = 41
S_MISMATCH = 42  # its one-step prediction error, 2
STATE_SIZE = 44

# --- sensors: one row per channel (.sensors.CHANNEL_NAMES order) ---------------------------
C_VX, C_VY, C_YAW, C_AY, C_IMPL_VY, C_IMPL_YAW, C_HITCH, C_ROAD = range(8)
N_CHANNELS = 8
# parameters
(
    Z_IDEAL,
    Z_RANDOM,
    Z_LAG_TICKS,
    Z_UPDATE_DT,
    Z_NOISE,
    Z_BIAS,
    Z_BIAS_RW,
    Z_QUANTUM,
    Z_DROPOUT,
    Z_HIST,
) = range(10)
SENSOR_SIZE = 10
# state
Y_NEXT, Y_WALK, Y_LAST, Y_LAST_SET, Y_VALUE, Y_VALUE_SET, Y_UPDATED, Y_COUNT, Y_POS, Y_DRAW = range(
    10
)
SENSOR_STATE = 10

# --- actuators: afs, rtv ---------------------------------------------------------------------
X_DEAD, X_DECAY, X_BAND, X_LIMIT, X_IDEAL = range(5)
ACTUATOR_SIZE = 5
W_Y, W_POS = 0, 1
ACTUATOR_STATE = 2

# --- metric accumulator ---------------------------------------------------------------------
# sums of squares e_y, e_z, δ_c, M_z; late sums δ_y, δ_z, χ₂−δ_y, χ₂−δ_z; peaks e_y, e_z, δ_c,
# Δ_f, M_z, θ; rows, late rows; saturated ticks.
A_SUMS, A_LATE, A_PEAKS, A_ROWS, A_LATE_ROWS, A_SAT = 0, 4, 8, 14, 15, 16
ACC_SIZE = 17

N_COLUMNS = 38
"""Columns of a row (:data:`.simulate.COLUMNS`)."""
