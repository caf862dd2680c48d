name: control
kind: topic
topic: control
type: std_msgs/msg/String
version: 2
encoding: json_string
max_bytes: 2097152
qos: {reliability: reliable, history: keep_all, depth: null, durability: volatile}
publishers: [coordinator]
subscribers: [evolution, rollout_worker, experience_filter, learner]
description: >-
  The coordinator's commands to every node (the generation clock, pause/resume, checkpoints, stop, and
  restore: every node goes back to a checkpoint after the learner was lost and restarted).
message:
  $schema: http://json-schema.org/draft-04/schema#
  title: 'control: the JSON object in data'
  type: object
  additionalProperties: false
  required: [schema, v, command, id, generation, checkpoint_dir]
  properties:
    schema:
      enum: [control]
      description: the contract's name
    v:
      enum: [2]
      description: the contract's version
    run:
      type: string
      maxLength: 16
      pattern: ^[0-9a-f]{16}$
      description: the run id of the run signature (nodes/auth.py); absent when signing is off
    mac:
      type: string
      maxLength: 32
      pattern: ^[0-9a-f]{32}$
      description: the run signature's MAC (nodes/auth.py); absent when signing is off
    command:
      enum: [run_generation, pause, resume, stop, checkpoint, restore]
      description: what to do
    id:
      type: string
      minLength: 1
      maxLength: 128
      description: the command's own id (new in version 2); a command sent again because its answer was late keeps
        its id, and a node that already did that work answers again without doing it twice
    generation:
      type: integer
      minimum: 0
      units: generations
      description: the generation the command refers to (the one to run, the one being checkpointed, or the one
        restored)
    expect_kept:
      type: array
      items:
        type: string
        maxLength: 128
      maxItems: 10000
      description: checkpoint command only; accepted trajectories the learner must hold before saving
    expect_rl:
      type: array
      items:
        type: string
        maxLength: 128
      maxItems: 10000
      description: 'checkpoint command only; the RL agent''s rollouts (its last noiseless evaluation) the learner
        must hold before saving: they enter RB_rl at the next training step (version 1 had no such field)'
    checkpoint_dir:
      type: string
      maxLength: 4096
      description: where to write checkpoint files (checkpoint command), the checkpoint.pt to go back to (restore
        command), empty otherwise
    attempt:
      type: integer
      minimum: 1
      description: restore command only; the run's restore count. Job and request ids of attempt k end in `.r<k>`;
        a node drops messages of an earlier attempt as stale
