"""Column and code constants shared by the batch kernel (tools/batch/kernel.py) and
its Python side (tools/batch/engine.py)."""

# ---- per-vehicle configuration columns (cfg[i, ...]) -------------------------------
C_DT, C_MAX_TILT, C_SUP_TILT_COS, C_SUP_RATE, C_MIX_B, C_MIX_D, C_W2MIN, C_W2MAX = range(8)
C_WMIN, C_WMAX, C_TAU, C_T_STEP, C_IMP_T0, C_IMP_T1 = range(8, 14)
C_WIND_X, C_WIND_Y, C_DRAG, C_KWIND, C_TURB, C_GUST_DUR, C_FX0, C_FY0, C_FZ0 = range(14, 23)
C_HOLD0 = 23
C_W_HOVER = 24  # the pre-roll's rotor command: the hover speed clamped to the motors' limits
N_CFG = 25
# ---- world flags ---------------------------------------------------------------------
W_WIND = 1  # mean wind or turbulence
W_GUST = 2
W_IMPULSE = 4
W_FB_NOISE = 8  # sensors = "feedback-noise" (sim_plant/feedback_noise.py)
W_NOISY = 16  # sensors = "noisy": the sensor models and the estimator fly in the kernel
# ---- outputs: acc[i, ...] streamed metrics -------------------------------------------
(A_LO, A_UP, A_REACHED, A_LAST_OUT, A_YMAX, A_SS_SUM, A_SQ_SUM, A_DIST_PEAK,
 A_DIST_LAST_OUT, A_SAT, A_MIN_COS, A_CHAT_SUM, A_CHAT_N, A_LAST) = range(14)
N_ACC = 14
# ---- divergence reasons (why[i]) -----------------------------------------------------
OK, NONFINITE_STATE, SUP_NONFINITE, SUP_TILT, SUP_RATE, TILT, BOX_XY, BOX_Z = range(8)
PRE_ROLL = 8  # the estimator was not ready within the pre-roll's limit
