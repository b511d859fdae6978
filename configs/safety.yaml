# defaults of s2r_cli.config.SafetyConfig; edit here or override with --set safety.KEY=VALUE
workspace_min_m:
- 0.15
- -0.45
- 0.0
workspace_max_m:
- 0.75
- 0.45
- 0.7
min_height_above_table_m: 0.012
max_step_per_action_m: 0.05
max_rotation_per_action_rad: 0.35
max_speed_m_s: 1.0
joint_margin_rad: 0.02
clip_policy_targets: false
