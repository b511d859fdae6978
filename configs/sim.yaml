# defaults of s2r_cli.config.SimConfig; edit here or override with --set sim.KEY=VALUE
time_step_s: 0.004166666666666667
control_rate_hz: 100.0
solver_iterations: 50
physics:
  cube_lateral_friction: 0.5
  cube_spinning_friction: 0.0
  cube_rolling_friction: 0.0
  cube_restitution: 0.0
  cube_mass_kg: 0.1
  cube_linear_damping: null
  cube_angular_damping: null
  table_lateral_friction: 0.5
  finger_lateral_friction: 1.0
  contact_stiffness_n_m: null
  contact_damping: null
