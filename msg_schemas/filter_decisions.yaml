name: filter_decisions
kind: topic
topic: filter_decisions
type: std_msgs/msg/String
version: 1
encoding: json_string
max_bytes: 4194304
qos: {reliability: reliable, history: keep_all, depth: null, durability: volatile}
publishers: [experience_filter]
subscribers: [evolution]
description: >-
  The experience filter's decisions over one phase of a generation: for each trajectory, its fitness and
  whether it was accepted into RB_pop (forwarded on kept).
message:
  $schema: http://json-schema.org/draft-04/schema#
  title: 'filter_decisions: the JSON object in data'
  type: object
  additionalProperties: false
  required: [schema, v, generation, phase, best_fitness, decisions]
  properties:
    schema:
      enum: [filter_decisions]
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
    generation:
      type: integer
      minimum: 0
      units: generations
      description: the generation decided on
    phase:
      enum: [evaluate, opm]
      description: which phase's trajectories (population evaluation, or the OPM candidates)
    best_fitness:
      type: number
      units: reward (return)
      description: the best fitness the filter compared against
    decisions:
      type: array
      items:
        type: object
        additionalProperties: false
        required: [job_id, index, fitness, accepted]
        properties:
          job_id:
            type: string
            minLength: 1
            maxLength: 128
            description: the trajectory's job id
          index:
            type: integer
            minimum: 0
            description: the individual's index
          fitness:
            type: number
            units: reward (return)
            description: the trajectory's fitness
          accepted:
            type: boolean
            description: true if the trajectory was forwarded on kept
      maxItems: 10000
      description: one entry per trajectory
