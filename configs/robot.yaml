# defaults of s2r_cli.config.RobotConfig; edit here or override with --set robot.KEY=VALUE
tcp_offset_m: 0.1034
tcp_yaw_rad: -0.7853981633974483
ready_q_rad:
- 0.0
- -0.7853981633974483
- 0.0
- -2.356194490192345
- 0.0
- 1.5707963267948966
- 0.7853981633974483
gripper_open_width_m: 0.08
gripper_closed_width_m: 0.0
gripper_force_n: 20.0
gripper_speed_m_s: 0.1
