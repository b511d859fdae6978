# defaults of s2r_cli.config.MetricsConfig; edit here or override with --set metrics.KEY=VALUE
spacing_m: 0.002
contact_z_m: 0.05
confidence: 0.95
