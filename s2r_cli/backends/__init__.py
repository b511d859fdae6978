"""Robot backends: ``sim`` (PyBullet), ``lab`` (franky -> franky-sim/MuJoCo), ``fr3`` (franky -> real arm)."""
