# defaults of s2r_cli.config.ExportConfig; edit here or override with --set export.KEY=VALUE
fps: null
max_state_staleness_s: 0.05
max_image_staleness_s: 0.25
camera_name: null
image_storage: video
vcodec: libsvtav1
image_writer_threads: 4
