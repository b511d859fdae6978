# defaults of s2r_cli.config.PerceptionConfig; edit here or override with --set perception.KEY=VALUE
feature: blob
hue_tolerance_deg: 20.0
min_saturation: 0.5
min_value: 0.08
min_visible_fraction: 0.5
occlusion_fit_below: 0.97
search_x_m:
- -0.2
- 1.0
search_y_m:
- -0.7
- 0.7
# the calibrated camera: s2r calibrate --table-plane --out FILE writes {H_px_to_table, z_m, width, height}
table_plane: null
