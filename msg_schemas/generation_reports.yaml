name: generation_reports
kind: topic
topic: generation_reports
type: std_msgs/msg/String
version: 1
encoding: json_string
max_bytes: 262144
qos: {reliability: reliable, history: keep_all, depth: null, durability: volatile}
publishers: [evolution]
subscribers: [coordinator]
description: >-
  Evolution's report at the end of each generation: every column of the metrics row (as in metrics.csv)
  under `row`; the coordinator adds its own columns and publishes it on metrics.
message:
  $schema: http://json-schema.org/draft-04/schema#
  title: 'generation_reports: the JSON object in data'
  type: object
  additionalProperties: false
  required: [schema, v, generation, row]
  properties:
    schema:
      enum: [generation_reports]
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
    attempt:
      type: integer
      minimum: 0
      description: the run's restore count when the generation ran (0 when absent); the coordinator takes only the
        current one's
    row:
      type: object
      maxProperties: 200
      description: 'the metrics row: column name -> value (number, string, bool or null)'
