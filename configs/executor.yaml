# defaults of s2r_cli.config.ExecutorConfig; edit here or override with --set executor.KEY=VALUE
kind: joint
max_step_m: 0.01
max_step_rad: 0.1
dynamics_factor: 0.3
