name: go_results
kind: topic
topic: go_results
type: std_msgs/msg/Float32MultiArray
version: 1
encoding: multiarray_json_header
max_bytes: 67108864
qos: {reliability: reliable, history: keep_all, depth: null, durability: volatile}
publishers: [learner]
subscribers: [evolution]
description: >-
  The individual after the gradient optimization operator, answering one go_requests message, or (variant
  pderl) the child of a distillation crossover, answering one distil_requests message.
message:
  $schema: http://json-schema.org/draft-04/schema#
  title: 'go_results: the JSON header in layout.dim[0].label'
  type: object
  additionalProperties: false
  required: [schema, v, request_id, generation, index, mean_q]
  properties:
    schema:
      enum: [go_results]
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
    generation:
      type: integer
      minimum: 0
      units: generations
      description: the request's generation
    index:
      type: integer
      minimum: 0
      description: 'the individual''s index in the population (a distillation: the child''s slot)'
    mean_q:
      type: [number, 'null']
      description: mean critic value Q(s, pi(s)) over the GO batches, null when no step was taken (and for a distillation)
segments:
  params:
    rows: 1
    columns: n_params
    units: float32 network parameters
    description: the optimized individual's flat actor parameters
