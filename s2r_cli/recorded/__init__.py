"""The read side of sessions: what was recorded, and which of it counts.

Every command that reads a replay or evaluation session (``gap-report``, ``identify``,
``export-lerobot``, ``rank-agreement``) reads it here, so that they agree on what a valid
recorded episode is and name the same reason for every episode they leave out:

* :func:`~s2r_cli.recorded.reader.read_session` opens a session folder to read it (never
  creates one: that is ``s2r_cli.rollout``'s side);
* :class:`~s2r_cli.recorded.rule.EpisodeRule` is the one validity rule: a label, a run that
  kept real time by the bound stored in the session's own config, object poses where needed;
* :func:`~s2r_cli.recorded.reader.recorded_episodes` pairs each entry with its bag and, given
  an expert set, its expert episode (:mod:`s2r_cli.recorded.checks`), and applies the rule;
* :mod:`~s2r_cli.recorded.camera_error`: the camera's measured object poses against the
  ground truth, where a bag holds both (the lab with ``--objects camera``).
"""
