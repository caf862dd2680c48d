name: distil_requests
kind: topic
topic: distil_requests
type: std_msgs/msg/Float32MultiArray
version: 1
encoding: multiarray_json_header
max_bytes: 268435456
qos: {reliability: reliable, history: keep_all, depth: null, durability: volatile}
publishers: [evolution]
subscribers: [learner]
description: >-
  Variant pderl: asks the learner for one child of PDERL's distillation crossover, made with its critic
  (Q-filtered behaviour cloning from the two parents on the states of the child's buffer, started from
  the worse parent); answered on go_results with the same request_id.
message:
  $schema: http://json-schema.org/draft-04/schema#
  title: 'distil_requests: the JSON header in layout.dim[0].label'
  type: object
  additionalProperties: false
  required: [schema, v, request_id, generation, index]
  properties:
    schema:
      enum: [distil_requests]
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
      description: unique id of this request, echoed in the result
    generation:
      type: integer
      minimum: 0
      units: generations
      description: the generation asking
    index:
      type: integer
      minimum: 0
      description: the population slot the child goes to
segments:
  better:
    rows: 1
    columns: n_params
    units: float32 network parameters
    description: the fitter parent's flat actor parameters
  worse:
    rows: 1
    columns: n_params
    units: float32 network parameters
    description: the other parent's flat actor parameters (the child starts from them)
  states:
    rows: S
    max_rows: 1000000
    columns: obs_dim
    units: observation units
    description: the states of the child's buffer (the latest half of each parent's), in buffer order
