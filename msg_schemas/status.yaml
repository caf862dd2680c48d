name: status
kind: topic
topic: status
type: std_msgs/msg/String
version: 1
encoding: json_string
max_bytes: 4194304
qos: {reliability: reliable, history: keep_last, depth: 1, durability: transient_local}
publishers: [coordinator]
subscribers: [any]
description: >-
  The run's state, republished on every change and periodically; transient local, so a late joiner
  (`ros2 topic echo`) sees the last one at once.
message:
  $schema: http://json-schema.org/draft-04/schema#
  title: 'status: the JSON object in data'
  type: object
  additionalProperties: false
  required: [schema, v, state, generation, frames, total_frames, test_score, nodes, message]
  properties:
    schema:
      enum: [status]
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
    state:
      enum: [starting, running, paused, stopping, done, failed]
      description: the run's state
    generation:
      type: integer
      minimum: 0
      units: generations
      description: the current (or last finished) generation
    frames:
      type: integer
      minimum: 0
      units: frames (environment steps)
      description: frames used so far
    total_frames:
      type: integer
      minimum: 0
      units: frames (environment steps)
      description: the frames budget T
    test_score:
      type: [number, 'null']
      units: reward (return)
      description: the last test score, null before the first test
    nodes:
      type: object
      additionalProperties:
        enum: [ok, stale, missing]
        description: ok (heartbeat fresh), stale (heartbeat late), missing (never seen or gone)
      maxProperties: 10000
      description: each supervised node's health, from its heartbeat on /diagnostics
    message:
      type: string
      maxLength: 4000
      description: a human-readable line (why it failed, what it waits for), may be empty
