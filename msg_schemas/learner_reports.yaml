name: learner_reports
kind: topic
topic: learner_reports
type: std_msgs/msg/String
version: 1
encoding: json_string
max_bytes: 65536
qos: {reliability: reliable, history: keep_all, depth: null, durability: volatile}
publishers: [learner]
subscribers: [evolution]
description: The learner's answer to one learner_requests message, after training.
message:
  $schema: http://json-schema.org/draft-04/schema#
  title: 'learner_reports: the JSON object in data'
  type: object
  additionalProperties: false
  required: [schema, v, request_id, op, generation, updates, m, critic_loss, rb_rl, rb_pop, total_updates, actor_version]
  properties:
    schema:
      enum: [learner_reports]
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
      description: the request answered
    op:
      enum: [train]
      description: the operation done
    generation:
      type: integer
      minimum: 0
      units: generations
      description: the request's generation
    updates:
      type: integer
      minimum: 0
      units: gradient steps
      description: TD3 updates done for this request
    m:
      type: [number, 'null']
      minimum: 0.0
      maximum: 1.0
      description: share of each batch drawn from RB_rl (eq. 25), null when no update was done
    critic_loss:
      type: [number, 'null']
      description: mean critic loss over the updates, null when no update was done
    rb_rl:
      type: integer
      minimum: 0
      units: transitions
      description: size of RB_rl after adding the new experience
    rb_pop:
      type: integer
      minimum: 0
      units: transitions
      description: size of RB_pop after adding the new experience
    total_updates:
      type: integer
      minimum: 0
      description: TD3 updates since the start of the run (GO needs a trained critic)
    actor_version:
      type: integer
      minimum: 0
      description: version of the RL actor after training (as published on rl_actor)
