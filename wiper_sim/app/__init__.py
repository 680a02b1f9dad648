"""Where a backend meets the trial, the recorder and the video: the one layer that wires them.

- twin.run_trial: a trial on the twin (optionally recorded and filmed);
- hardware_run.run_hardware_trial: a trial on the physical cell (optionally recorded);
- dry_run.dry_run_plan: the trial's motions planned against a virtual arm, nothing moved;
- replay.replay_log: a recorded run back through the pipeline; replay_twin.replay_twin: on the twin;
- render.render_views: the gripper camera's and the overview camera's pictures of a scenario.

The CLI calls these; so can a notebook or a benchmark.
"""
