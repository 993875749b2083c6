# The paper's simulation vehicle (Table 1): quadrotor + planar 2-link arm.
# Units are in every key name. Load with UamParams.from_yaml("vehicles/paper.yaml").
model:
  body_mass_kg: 1.8
  body_inertia_kg_m2: [1.24, 1.24, 2.48]
  link1_mass_kg: 0.5
  link1_inertia_kg_m2: [1.0e-3, 1.0e-3, 0.0]
  link1_length_m: 0.15
  link2_mass_kg: 0.5
  link2_inertia_kg_m2: [1.0e-3, 1.0e-3, 0.0]
  link2_length_m: 0.15
  arm_mount_offset_m: [0.0, 0.0, 0.0]
  gravity_m_s2: 9.81
