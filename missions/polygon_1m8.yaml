# Paper Section 6 (flight test): climb to 1.8 m, then track a polygon with the CNGFTSM
# controller while a fan blows: off, then its first gear, then its second gear during the
# tracking, as the paper's fan went (the simulator's wind schedule below).
#
# The paper does not give the polygon; this is a regular hexagon with 0.5 m sides (1 m across,
# 3 m around) starting and ending at the start point, flown at a gentle 0.3 m/s: every side
# starts and ends at rest, the speed ramps are smooth (peak acceleration 0.3 m/s^2, i.e. a
# tilt of only 1.75 deg is needed; jerk <= 0.8 m/s^3), so the vehicle stops at each corner
# instead of cutting it. The paper's result: mean error < 0.02 m per axis; our target 0.01 m.
#
# Main job: uam-offboard fly missions/polygon_1m8.yaml --sim
name: polygon_1m8
description: "Paper Sec. 6: hexagon (0.5 m sides) at 1.8 m, 0.3 m/s, sim wind off -> gear 1 -> gear 2, CNGFTSM"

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
    # alpha 2, lam 1.5 (was 3, 3): margin against PX4's attitude-loop lag over the field
    # spread (campaigns/robustness_cngftsm.yaml; docs/campaigns.md "Gains")
    position: {alpha: [2.0, 2.0, 2.0], lam: [1.5, 1.5, 1.5], boundary_layer: 0.02}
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
  sensors: indoor_mocap      # a motion-capture lab feeding EKF2, as the paper's flight test
  # The paper (Sec. 6) says only that the wind went "from zero to the first-gear wind to the
  # second-gear wind" during the tracking, not when. Times here count from lift-off: the
  # tracking starts about 7 s (in-process loop) to 10 s (over MAVLink) after it and lasts
  # 25 s, so the fan is off for the first hold, goes to gear 1 while the hexagon starts and to
  # gear 2 (its 2 s spin-up included) for its second half and the last hold.
  wind_schedule:
    - {at_s: 0.0, gear: 0}
    - {at_s: 14.0, gear: 1}
    - {at_s: 22.0, gear: 2}
  wind_schedule_from: takeoff
  wind_to_azimuth_deg: 90.0  # blowing towards the east
  wind_gear: 2               # the gear the schedule ends in (fly --wind G: constant gear G)
  disturbance: none
  turbulence: false
  seed: 1
