"""Pose math: quaternions ``(x, y, z, w)``, poses as 7-vectors ``(x, y, z, qx, qy, qz, qw)`` in metres."""
