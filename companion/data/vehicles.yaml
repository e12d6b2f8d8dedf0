# Vehicle classes for the kinematic point-mass model (paper section 2.3, eqs 2-8).
#
# tau_*: first-order time constants of the response to flight-path angle, bank and speed
# references [s]; limits bound the references the controllers may command.
# Sources are ArduPilot's documented parameter defaults and tuning guides (ardupilot.org,
# "Complete Parameter List" for Plane and Copter); where a number is our own engineering choice it
# says so. These are starting points to be refined from real step responses (paper 2.3).
#
# frame: plane (ArduPlane, Q_ENABLE=0, the default), quadplane (ArduPlane with Q_ENABLE=1: VTOL
# take-off and landing, fixed-wing cruise) or copter (ArduCopter).
classes:
  fixed-wing-small:
    description: small electric fixed-wing (ArduPlane defaults, e.g. a 1.5-2 m foam airframe)
    tau_gamma_s: 0.5     # PTCH2SRV_TCONST / PTCH_RATE_... default 0.5 s (pitch time constant)
    tau_phi_s: 0.5       # RLL2SRV_TCONST default 0.5 s (roll time constant)
    tau_v_s: 5.0         # TECS_TIME_CONST default 5 s (speed/height loop)
    v_min_mps: 9.0       # AIRSPEED_MIN (ARSPD_FBW_MIN) default 9 m/s
    v_max_mps: 22.0      # AIRSPEED_MAX (ARSPD_FBW_MAX) default 22 m/s
    phi_max_deg: 45.0    # ROLL_LIMIT_DEG (LIM_ROLL_CD 4500) default 45 deg
    gamma_max_deg: 20.0  # PTCH_LIM_MAX_DEG (LIM_PITCH_MAX 2000) default 20 deg
    gamma_min_deg: -25.0 # PTCH_LIM_MIN_DEG (LIM_PITCH_MIN -2500) default -25 deg
  fixed-wing-agile:
    description: agile fixed-wing / flying wing tuned tighter (ArduPlane tuning guide ranges)
    tau_gamma_s: 0.35    # tuning guide: lower TCONST (0.3-0.4 s) for responsive airframes
    tau_phi_s: 0.3
    tau_v_s: 3.0         # TECS_TIME_CONST reduced toward its lower documented range (3 s)
    v_min_mps: 12.0
    v_max_mps: 30.0
    phi_max_deg: 55.0    # ROLL_LIMIT_DEG raised (our choice, within the 0-90 deg range)
    gamma_max_deg: 25.0
    gamma_min_deg: -30.0
  multirotor-delivery:
    description: delivery multirotor flying coordinated turns in forward flight (ArduCopter defaults)
    tau_gamma_s: 0.8     # our choice: vertical path response of PSC_POSZ/PSC_VELZ loops
    tau_phi_s: 0.15      # ATC_INPUT_TC default 0.15 s (attitude input time constant)
    tau_v_s: 2.0         # WPNAV_ACCEL 2.5 m/s^2 (250 cm/s^2) reaches 5 m/s in 2 s
    v_min_mps: 3.0       # our choice: the model needs v > 0 (psi_dot = g tan(phi) / v)
    v_max_mps: 20.0      # WPNAV_SPEED range upper end 20 m/s (2000 cm/s)
    phi_max_deg: 30.0    # ANGLE_MAX default 30 deg (3000 cdeg)
    gamma_max_deg: 15.0  # our choice: climb of ~2.5 m/s (PILOT_SPEED_UP 250 cm/s) at 10 m/s
    gamma_min_deg: -10.0 # our choice: descent of ~1.5 m/s (PILOT_SPEED_DN 150 cm/s) at 10 m/s
    frame: copter        # ArduCopter (MAV_TYPE_QUADROTOR): takes off and lands vertically
  quadplane-small:
    description: small QuadPlane (fixed-wing-small in cruise, VTOL take-off and landing)
    tau_gamma_s: 0.5
    tau_phi_s: 0.5
    tau_v_s: 5.0
    v_min_mps: 9.0
    v_max_mps: 22.0
    phi_max_deg: 45.0
    gamma_max_deg: 20.0
    gamma_min_deg: -25.0
    frame: quadplane     # ArduPlane Q_ENABLE=1
