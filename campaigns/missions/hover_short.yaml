# A short hover for the campaign tests (campaigns/smoke.yaml): 1 m start point, 6 s of hold
# with the arm swinging (the paper's profile), CNGFTSM with the shipped gains.
name: hover_short
description: "6 s hover at 1 m with the paper's arm swing (campaign smoke tests)"

takeoff:
  altitude_m: 1.0
  settle_s: 1.0

segments:
  - type: hold
    duration_s: 6.0

arm:
  profile: paper_swing

controller:
  name: cngftsm
  gains:
    position: {alpha: [3.0, 3.0, 3.0], lam: [3.0, 3.0, 3.0], boundary_layer: 0.02}
    rbf_position: {delta: 0.3, width: 2.0}
  handover: estimate
  attitude_lead_s: 0.1

loop_rate_hz: 100

safety:
  geofence: {shape: cylinder, radius_m: 10.0, max_altitude_m: 10.0}
  max_speed_m_s: 1.0
  max_tilt_deg: 35.0

sim:
  disturbance: none
  wind_gear: 1
  seed: 1
