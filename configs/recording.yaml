# defaults of s2r_cli.config.RecordingConfig; edit here or override with --set recording.KEY=VALUE
state_rate_hz: 100.0
image_every_action: true
