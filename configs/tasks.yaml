# defaults of s2r_cli.config.TasksConfig; edit here or override with --set tasks.KEY=VALUE
region_x_m:
- 0.4
- 0.6
region_y_m:
- -0.2
- 0.2
push_distance_m: 0.12
success_distance_m: 0.06
max_lateral_drift_m: 0.05
other_cube_max_motion_m: 0.01
min_clearance_m: 0.1
