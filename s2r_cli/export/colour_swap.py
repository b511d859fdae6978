"""``export-lerobot --colour-swap``: each episode once more with the two cubes' colours swapped.

Why: the vision ACT's commonest failure on the lab is pushing the *other* cube (docs/results.md,
run 10): it has not bound the task's colour to the cube of that colour. The swapped copy of an
episode shows the same motion with the cubes' colours exchanged and the task's colour with them
(``push_left_red`` -> ``push_left_blue``), so the scene's geometry can no longer tell which cube
to push; only the colour can. The actions stay as they are: the pushed cube is where it was.

What changes in the copy:

* every camera image: the two cubes' colours swap (:func:`s2r_cli.policy.recolour.swap_colours`:
  by chromaticity, the shading kept; table, robot and background stay);
* the instruction and task (the LeRobot ``task``) and the environment state: the task's one-hot
  and each object's columns (``red.x`` <-> ``blue.x``) swap places;
* ``source_id``: ``<id>+swap``, so a resumed export knows which copies it wrote.

It needs exactly the two colours of :data:`s2r_cli.tasks.COLORS` in ``scene.cubes``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace

from s2r_cli.errors import RequestError, choices
from s2r_cli.export.episode import ExportEpisode
from s2r_cli.policy.framing import Framing
from s2r_cli.policy.recolour import RGB, swap_colours
from s2r_cli.tasks import ALL_TASKS, COLORS, Task, find_task

SWAP_SUFFIX = "+swap"


def cube_colours(cubes: Sequence[tuple[str, Sequence[float]]]) -> dict[str, RGB]:
    """``name -> rgb`` (0-1) of the scene's cubes, checked: the two colours of the tasks."""
    colours = {name: (float(c[0]), float(c[1]), float(c[2])) for name, c in cubes}
    if sorted(colours) != sorted(COLORS):
        raise RequestError(
            f"{{colour_swap}}: needs the cubes {choices(COLORS)} in scene.cubes, the source "
            f"has {choices(colours) if colours else 'none'}"
        )
    for name, rgb in colours.items():
        if min(rgb) <= 0.0:
            raise RequestError(
                f"{{colour_swap}}: cube {name!r} rgb {list(rgb)}: expected every channel > 0 "
                "(the swap scales channel by channel)"
            )
    return colours


def _swapped(task: Task) -> Task:
    return Task(task.direction, task.other_color)


def _swapped_task_name(name: str) -> str:
    task = find_task(name)
    if task is None:
        raise RequestError(f"{{colour_swap}}: unknown task {name!r}")
    return _swapped(task).name


def _swapped_column(name: str) -> str:
    head, dot, tail = name.partition(".")
    if head == "task":
        return f"task.{_swapped_task_name(tail)}"
    if head in COLORS and dot:
        return f"{next(c for c in COLORS if c != head)}.{tail}"
    return name


def _task_of(episode: ExportEpisode, option: str) -> Task:
    """The task whose instruction the episode has (``option``: the request field that needs it)."""
    task = next((t for t in ALL_TASKS if t.instruction == episode.instruction), None)
    if task is None:
        raise RequestError(
            f"{{{option}}}: episode {episode.episode_id} ({episode.source_path}): "
            f"instruction {episode.instruction!r} names none of the tasks"
        )
    return task


def colour_swapped(episode: ExportEpisode, colours: Mapping[str, RGB]) -> ExportEpisode:
    """The episode's colour-swapped copy (see the module doc)."""
    other = _swapped(_task_of(episode, "colour_swap"))
    a, b = colours[COLORS[0]], colours[COLORS[1]]
    images = {cam: swap_colours(img, a, b) for cam, img in episode.images.items()}
    env_state = episode.env_state
    if env_state is not None:
        names = list(episode.env_state_names)
        order = [names.index(_swapped_column(n)) for n in names]
        env_state = env_state[:, order]
    return replace(
        episode,
        instruction=other.instruction,
        images=images,
        env_state=env_state,
        source_id=episode.source_id + SWAP_SUFFIX,
    )


def with_target_colour(episode: ExportEpisode, framing: Framing) -> ExportEpisode:
    """``export-lerobot --target-colour``: the episode as ``framing`` (one with a target colour,
    :mod:`s2r_cli.policy.framing`) shows it to the policy. An episode whose task the framing
    recolours is replaced by its colour-swapped copy, under its own ``source_id`` (it is that
    episode's one export); the others are returned as they are."""
    if not framing.recolours(_task_of(episode, "target_colour")):
        return episode
    return replace(colour_swapped(episode, dict(framing.cube_rgb)), source_id=episode.source_id)
