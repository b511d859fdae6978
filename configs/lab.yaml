# defaults of s2r_cli.config.LabConfig; edit here or override with --set lab.KEY=VALUE
host: 127.0.0.1
placement_error_std_m: 0.012
placement_error_max_m: 0.034
pointing_height_m: 0.08
# the operator's hands: centring a cube between the lowered fingertips (camera calibration),
# and moving it by the guide's told correction (scaled by 1 + N(0, scale error), plus a fresh error)
centring_error_std_m: 0.0015
correction_error_std_m: 0.0015
correction_scale_error: 0.1
seed: 0
# wall: real time, as a real cell (default); lockstep: the lab's own clock, one 1 ms tick per
# libfranka exchange (repeatable, load-proof, faster than real time when the CPU has room)
clock: wall
realtime_min_sim_wall: 0.5
realtime_window_ms: 500
max_missed_commands: 20
realtime_retries: 2
physics:
  cube_friction:
  - 0.5
  - 0.005
  - 0.0001
  table_friction:
  - 0.5
  - 0.005
  - 0.0001
  cube_mass_kg: 0.1
