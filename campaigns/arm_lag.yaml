# How the arm servo's lag costs tracking accuracy: the paper's hover (Sec. 5.1, the arm
# swinging, Eq. 39-40 disturbances) with the servo lag swept from 20 ms to 0.5 s and every
# other factor at its default, CNGFTSM; the flight's state carries the measured joint angles
# (flight/setpoint.py: the telemetry's arm_rad while fresh), and the COM reference is built
# from the same joints (control/kernels.py; before, from the reference joints, which cost up to
# 2 mm at 0.5 s of lag: docs/campaigns.md "Arm servo lag"). campaigns/arm_lag_commanded.yaml
# flies the same draws with the commanded joints instead. Run:
#   nice -n 5 uam-offboard campaign campaigns/arm_lag.yaml --jobs 2 --out campaign_out/arm_lag
name: arm_lag
seed: 17
runs: 20
robustness: false
missions: [../missions/hover.yaml]
controllers: [cngftsm]
factors:
  arm_servo_lag_s: {dist: uniform, low: 0.02, high: 0.5}
