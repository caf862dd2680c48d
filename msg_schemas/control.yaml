name: control
kind: topic
topic: control
type: std_msgs/msg/String
version: 1
encoding: json_string
qos: {reliability: reliable, history: keep_all, depth: null, durability: volatile}
publishers: [coordinator]
subscribers: [evolution, rollout_worker, experience_filter, learner]
description: The coordinator's commands to every node (the generation clock, pause/resume, checkpoints, stop).
fields:
  command:
    type: str
    enum: [run_generation, pause, resume, stop, checkpoint]
    description: what to do
  generation:
    type: int
    min: 0
    units: generations
    description: the generation the command refers to (the one to run, or the one being checkpointed)
  expect_kept:
    type: list[str]
    optional: true
    description: checkpoint command only; accepted trajectories the learner must hold before saving
  checkpoint_dir:
    type: str
    description: where to write checkpoint files (checkpoint command), empty otherwise
