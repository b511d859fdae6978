"""Map the typed :class:`~s2r_cli.config.Config` onto the PyBullet scene parameters."""

from __future__ import annotations

from s2r_cli.backends.sim.scene import SimSceneParams
from s2r_cli.config import Config


def sim_params_from_config(config: Config) -> SimSceneParams:
    scene, cam, robot = config.scene, config.camera, config.robot
    return SimSceneParams(
        time_step_s=config.sim.time_step_s,
        control_rate_hz=config.sim.control_rate_hz,
        solver_iterations=config.sim.solver_iterations,
        speed_factor=config.executor.dynamics_factor,
        cartesian_step_m=config.executor.max_step_m,
        cartesian_step_rad=config.executor.max_step_rad,
        gripper_open_width_m=robot.gripper_open_width_m,
        gripper_closed_width_m=robot.gripper_closed_width_m,
        gripper_force_n=robot.gripper_force_n,
        gripper_speed_m_s=robot.gripper_speed_m_s,
        tcp_offset_m=robot.tcp_offset_m,
        table_x_m=scene.table_x_m,
        table_y_m=scene.table_y_m,
        physics=config.sim.physics,
        cube_names=tuple(c.name for c in scene.cubes),
        cube_rgba=tuple(c.rgba for c in scene.cubes),
        cube_size_m=scene.cube_size_m,
        camera_eye_m=cam.eye_m,
        camera_target_m=cam.target_m,
        camera_up=cam.up,
        camera_fov_deg=cam.fov_deg,
        camera_width=cam.width,
        camera_height=cam.height,
    )
