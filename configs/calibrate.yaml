# defaults of s2r_cli.config.CalibrateConfig; edit here or override with --set calibrate.KEY=VALUE
# guided placement (--objects camera): a cube the camera measures within this of its target is in place
placement_tolerance_m: 0.005
# corrections asked before a placement is taken as it is (0: no guidance; fr3: the operator may accept sooner)
max_guide_rounds: 6
# camera calibration (s2r calibrate --table-plane): the fingertips this far above the cube's top
centring_clearance_m: 0.01
# ... and the pointer backs off this far towards the robot, out of the camera's view, before the frame
park_back_m: 0.15
# ... and up to this height (TCP z)
park_z_m: 0.3
# a point farther than this from the robust fit is an outlier (a misdetection, a cube knocked off)
ransac_threshold_m: 0.01
