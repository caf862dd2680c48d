name: rl_actor
kind: topic
topic: rl_actor
type: std_msgs/msg/Float32MultiArray
version: 2
encoding: multiarray_json_header
max_bytes: 67108864
qos: {reliability: reliable, history: keep_last, depth: 1, durability: transient_local}
publishers: [learner]
subscribers: [evolution, any]
description: >-
  The RL (TD3) actor's parameters, published after every training step ("actor parameters published on
  synchronization"): evolution uses the latest version for the RL agent's episodes and synchronization.
  With record:=true the coordinator listens too, and puts the actor of each generation with a
  synchronization into the run's bag (serl_ros/bag.py).
message:
  $schema: http://json-schema.org/draft-04/schema#
  title: 'rl_actor: the JSON header in layout.dim[0].label'
  type: object
  additionalProperties: false
  required: [schema, v, version, updates, generation, attempt]
  properties:
    schema:
      enum: [rl_actor]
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
    version:
      type: integer
      minimum: 0
      description: actor version, incremented at each publication
    updates:
      type: integer
      minimum: 0
      units: gradient steps
      description: total TD3 updates so far
    generation:
      type: integer
      minimum: 0
      units: generations
      description: the generation of the training request that produced this actor
    attempt:
      type: integer
      minimum: 0
      description: 'the run''s restore count when it was published (new in version 2): after a restore, an actor
        of an abandoned attempt that arrives late is stale, whatever its version'
segments:
  params:
    rows: 1
    columns: n_params
    units: float32 network parameters
    description: the RL actor's flat parameters
