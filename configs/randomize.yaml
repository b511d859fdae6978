# defaults of s2r_cli.config.RandomizeConfig: the ranges of generate-experts --randomize
# (drawn once per episode); edit here or override with --set randomize.KEY=VALUE
cube_mass_kg: [0.07, 0.14]
cube_lateral_friction: [0.35, 0.7]
table_lateral_friction: [0.35, 0.7]
light_direction_jitter_deg: 30.0
light_intensity: [0.7, 1.3]
colour_jitter: 0.08
camera_position_jitter_m: 0.02
image_noise_std: 3.0
