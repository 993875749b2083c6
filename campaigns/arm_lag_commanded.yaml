# campaigns/arm_lag.yaml's draws (the same seed: the same servo lags, k for k) with the
# commanded joints in the flight's state instead of the measured ones - a vehicle without
# joint encoders, the design before the measured joints were used (the state's joints are then
# the reference's, so the COM reference is the same either way). Run:
#   nice -n 5 uam-offboard campaign campaigns/arm_lag_commanded.yaml --jobs 2 --out campaign_out/arm_lag_commanded
name: arm_lag_commanded
seed: 17
runs: 20
robustness: false
missions: [../missions/hover.yaml]
controllers: [cngftsm]
factors:
  arm_servo_lag_s: {dist: uniform, low: 0.02, high: 0.5}
  arm_telemetry: false         # no joint encoders: the state uses the commanded joints
