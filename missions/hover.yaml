# Paper Section 5.1 "Aerial hovering": hold the initial position for 30 s while the arm swings
# (phi1 = sin(0.5 t), phi2 = cos(0.5 t) clipped to +-pi/3 and +-pi/6 rad), under the external
# disturbances of Eq. (39)-(40) in the built-in simulator.
#
# Flying through PX4 attitude setpoints: take off to 2 m first, then the paper's "(0, 0, 0)"
# is that start point (every segment position is relative to the start point).
# Check it: uam-offboard check missions/hover.yaml
name: hover
description: "Paper Sec. 5.1: hover 30 s at the start point (2 m) with the arm swinging"

takeoff:
  altitude_m: 2.0            # start point (0, 0, 2) m from home, z up

segments:
  - type: hold
    duration_s: 30.0         # paper: t in [0, 30] s

arm:
  profile: paper_swing       # phi1 = sin(0.5 t) in +-pi/3, phi2 = cos(0.5 t) in +-pi/6 [rad]

controller:
  name: cngftsm              # NGFTSM + RBF (the paper's CNGFTSM)
  gains:                     # tuned in the sim for PX4's slower attitude loop (docs/flying.md)
    # alpha 2.5, lam 1.75 (was 3, 3): with alpha = lam = 3 PX4's attitude-loop lag over the
    # field spread drove a limit cycle into the speed rule in 17 of 40 draws, 0 of 40 now;
    # the polygon's alpha 2 / lam 1.5 is too soft here (5 of 40: Eq. 39's force steps push
    # it past the 1 m/s rule) (campaigns/robustness_missions_cngftsm*.yaml; docs/campaigns.md
    # "Results" 4)
    position: {alpha: [2.5, 2.5, 2.5], lam: [1.75, 1.75, 1.75], boundary_layer: 0.02}
    rbf_position: {delta: 0.3, width: 2.0}
  handover: estimate         # preload the RBF with the wind PX4's hold is fighting
  attitude_lead_s: 0.1       # lead for PX4's attitude-loop lag (the sim's; docs/flying.md)

loop_rate_hz: 100

safety:
  geofence: {shape: cylinder, radius_m: 10.0, max_altitude_m: 10.0}
  # 1.25 (was 1.0): the reference is at rest, but Eq. (39)'s force steps (12 N at t = 10 s,
  # 11 N at 20 s on the 2.8 kg vehicle) kick it to 1.06 m/s at most (0.86 median; 100
  # field-spread draws, docs/campaigns.md "Results" 6), and 1.0 sat inside that: the limit
  # is the reference's peak + that response, rounded up to 0.25 m/s, as in square/spiral
  max_speed_m_s: 1.25
  max_tilt_deg: 35.0

sim:
  sensors: indoor_mocap      # a motion-capture lab feeding EKF2 (the default)
  disturbance: paper         # Eq. (39)-(40)
  wind_gear: 0
  seed: 1
