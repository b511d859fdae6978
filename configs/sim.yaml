# defaults of s2r_cli.config.SimConfig; edit here or override with --set sim.KEY=VALUE
time_step_s: 0.004166666666666667
control_rate_hz: 100.0
solver_iterations: 50
