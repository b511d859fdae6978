# defaults of s2r_cli.config.ExpertConfig; edit here or override with --set expert.KEY=VALUE
m_chunks: 8
k_actions: 8
approach_z_m: 0.12
push_z_m: 0.025
retract_z_m: 0.15
standoff_m: 0.09
max_attempts: 20
