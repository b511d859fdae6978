# defaults of s2r_cli.config.CameraConfig; edit here or override with --set camera.KEY=VALUE
name: front
eye_m:
- 1.25
- 0.0
- 0.65
target_m:
- 0.45
- 0.0
- 0.0
up:
- 0.0
- 0.0
- 1.0
fov_deg: 50.0
width: 256
height: 256
