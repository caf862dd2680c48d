name: learner_requests
kind: topic
topic: learner_requests
type: std_msgs/msg/String
version: 1
encoding: json_string
max_bytes: 2097152
qos: {reliability: reliable, history: keep_all, depth: null, durability: volatile}
publishers: [evolution]
subscribers: [learner]
description: >-
  Asks the learner to train TD3 once all the listed kept trajectories have arrived; answered on
  learner_reports with the same request_id.
message:
  $schema: http://json-schema.org/draft-04/schema#
  title: 'learner_requests: the JSON object in data'
  type: object
  additionalProperties: false
  required: [schema, v, request_id, op, generation, frames, t_frac, expect_rl, expect_kept]
  properties:
    schema:
      enum: [learner_requests]
      description: the contract's name
    v:
      enum: [1]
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
    request_id:
      type: string
      minLength: 1
      maxLength: 128
      description: unique id of this request, echoed in the report
    op:
      enum: [train]
      description: the operation
    generation:
      type: integer
      minimum: 0
      units: generations
      description: the generation asking
    frames:
      type: integer
      minimum: 0
      units: frames (environment steps)
      description: total frames so far (the number of updates is frames since the last training)
    t_frac:
      type: number
      minimum: 0.0
      maximum: 1.0
      description: t/T, frames so far over the frames budget (for m = k(1 - t/T))
    expect_rl:
      type: array
      items:
        type: string
        maxLength: 128
      maxItems: 10000
      description: 'job ids of the RL agent''s rollouts (on rollouts) the learner must hold before training: its
        exploring episodes of this generation and the noiseless evaluation of the previous one; they enter RB_rl
        first, in canonical order (generation, then exploring before evaluation)'
    expect_kept:
      type: array
      items:
        type: string
        maxLength: 128
      maxItems: 10000
      description: job ids of the kept trajectories the learner must hold before training
