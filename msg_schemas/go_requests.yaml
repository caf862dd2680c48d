name: go_requests
kind: topic
topic: go_requests
type: std_msgs/msg/Float32MultiArray
version: 2
encoding: multiarray_json_header
max_bytes: 67108864
qos: {reliability: reliable, history: keep_all, depth: null, durability: volatile}
publishers: [evolution]
subscribers: [learner]
description: >-
  Asks the learner to apply the gradient optimization operator (GO) to one individual with its critic;
  answered on go_results with the same request_id. The `group` requests of one generation are applied
  together (one ensemble, in `position` order), as serl-train applies them, so the learner answers once all
  of them have arrived.
message:
  $schema: http://json-schema.org/draft-04/schema#
  title: 'go_requests: the JSON header in layout.dim[0].label'
  type: object
  additionalProperties: false
  required: [schema, v, request_id, generation, index, group, position]
  properties:
    schema:
      enum: [go_requests]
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
      description: the individual's index in the population
    group:
      type: integer
      minimum: 1
      maximum: 1000
      description: how many individuals this generation's GO applies to (requests that go together)
    position:
      type: integer
      minimum: 0
      maximum: 999
      description: this request's place in its group (below `group`); the order the operator takes them in
segments:
  params:
    rows: 1
    columns: n_params
    units: float32 network parameters
    description: the individual's flat actor parameters
