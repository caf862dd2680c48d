name: metrics
kind: topic
topic: metrics
type: std_msgs/msg/String
version: 1
encoding: json_string
max_bytes: 262144
qos: {reliability: reliable, history: keep_last, depth: 100, durability: volatile}
publishers: [coordinator]
subscribers: [any]
description: The metrics row of each finished generation, as written to metrics.csv.
message:
  $schema: http://json-schema.org/draft-04/schema#
  title: 'metrics: the JSON object in data'
  type: object
  additionalProperties: false
  required: [schema, v, generation, row]
  properties:
    schema:
      enum: [metrics]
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
      description: the finished generation
    row:
      type: object
      maxProperties: 200
      description: 'the metrics row: column name -> value (number, string, bool or null)'
