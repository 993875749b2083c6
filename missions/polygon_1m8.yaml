# Paper Section 6 (flight test): climb to 1.8 m, then track a polygon with the CNGFTSM
# controller while a fan blows (here: the simulator's second wind gear).
#
# The paper does not give the polygon; this is a regular hexagon with 0.5 m sides (1 m across,
# 3 m around) starting and ending at the start point, flown at a gentle 0.3 m/s: every side
# starts and ends at rest, the speed ramps are smooth (peak acceleration 0.3 m/s^2, i.e. a
# tilt of only 1.75 deg is needed; jerk <= 0.8 m/s^3), so the vehicle stops at each corner
# instead of cutting it. The paper's result: mean error < 0.02 m per axis; our target 0.01 m.
#
# Main job: uam-offboard fly missions/polygon_1m8.yaml --sim
name: polygon_1m8
description: "Paper Sec. 6: hexagon (0.5 m sides) at 1.8 m, 0.3 m/s, sim wind gear 2, CNGFTSM"

takeoff:
  altitude_m: 1.8
  settle_s: 2.0

segments:
  - type: hold
    duration_s: 3.0
  - type: polygon
    # corners (x north, y west, z up) from the start point; the centre is (0.5, 0, 0)
    vertices_m:
      - [0.0, 0.0, 0.0]
      - [0.25, -0.4330127, 0.0]
      - [0.75, -0.4330127, 0.0]
      - [1.0, 0.0, 0.0]
      - [0.75, 0.4330127, 0.0]
      - [0.25, 0.4330127, 0.0]
    speed_m_s: 0.3
    accel_m_s2: 0.3
    laps: 1
  - type: hold
    duration_s: 3.0

arm:
  profile: fixed
  angles_rad: [0.0, 0.0]     # hanging below the body

controller:
  name: cngftsm
  gains:                     # tuned in the sim for PX4's slower attitude loop (docs/flying.md)
    position: {alpha: [3.0, 3.0, 3.0], lam: [3.0, 3.0, 3.0], boundary_layer: 0.02}
    rbf_position: {delta: 0.3, width: 2.0}
  handover: estimate         # preload the RBF with the wind PX4's hold is fighting
  attitude_lead_s: 0.1       # lead for PX4's attitude-loop lag (the sim's; docs/flying.md)

loop_rate_hz: 100

safety:
  geofence: {shape: cylinder, radius_m: 5.0, max_altitude_m: 4.0}
  min_altitude_m: 0.5
  max_speed_m_s: 1.0
  max_tilt_deg: 25.0

sim:
  wind_gear: 2
  disturbance: none
  turbulence: false
  seed: 1
