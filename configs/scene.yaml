# defaults of s2r_cli.config.SceneConfig; edit here or override with --set scene.KEY=VALUE
table_x_m:
- -0.2
- 1.0
table_y_m:
- -0.7
- 0.7
cube_size_m: 0.05
cubes:
- name: red
  rgba:
  - 0.85
  - 0.1
  - 0.1
  - 1.0
- name: blue
  rgba:
  - 0.1
  - 0.2
  - 0.85
  - 1.0
